//! The Debian package (`make deb`): `scripts/deb.sh` packs this build's binary with the
//! package's files; the package is checked as dpkg sees it (`dpkg-deb --info`, `--contents`),
//! unpacked into a scratch root (`dpkg -x`), its unit verified (`systemd-analyze verify`),
//! its udev rules parsed (here, and by `udevadm test` in a private mount namespace), and
//! the unpacked binary run from the unpacked paths: `doctor` and a 5 s `run` against the
//! in-process simulator, with the installed behavior set.
//!
//! The package is made from the test build's binary, so the test needs no second build;
//! `make deb` runs the same script on the release binary.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn run(cmd: &mut Command) -> Output {
    let shown = format!("{cmd:?}");
    let o = cmd
        .output()
        .unwrap_or_else(|e| panic!("{shown}: {e} (is it installed? `make deps`)"));
    assert!(
        o.status.success(),
        "{shown}: {}\n{}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn text(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Packs the test build's binary with the script `make deb` runs.
fn build_deb(out: &Path) -> PathBuf {
    let deb = out.join("omnipilot.deb");
    run(Command::new(root().join("scripts/deb.sh"))
        .arg(env!("CARGO_BIN_EXE_omnipilot"))
        .arg(&deb));
    deb
}

/// The files of a folder of the repository, as the package must hold them.
fn files_in(dir: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(root().join(dir))
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn the_package_installs_into_a_scratch_root_and_runs_from_there() {
    let _timing = crate::alone();
    let tmp = tempfile::tempdir().unwrap();
    let deb = build_deb(tmp.path());

    // What dpkg reads: the control fields and the conffile.
    let info = text(&run(Command::new("dpkg-deb").arg("--info").arg(&deb)));
    for field in [
        "Package: omnipilot",
        "Version: 0.1.0-1",
        "Architecture: amd64",
        "Section: science",
    ] {
        assert!(info.contains(field), "{field}:\n{info}");
    }
    let depends = info
        .lines()
        .find_map(|l| l.trim().strip_prefix("Depends: "))
        .unwrap_or_else(|| panic!("no Depends:\n{info}"));
    assert!(
        depends.contains("libc6") && depends.contains("adduser"),
        "{depends}"
    );
    let conffiles = text(&run(Command::new("dpkg-deb")
        .arg("--info")
        .arg(&deb)
        .arg("conffiles")));
    assert_eq!(
        conffiles.trim(),
        "/etc/omnipilot/behavior.toml",
        "{conffiles}"
    );

    // What it installs, with the modes that matter.
    let contents = text(&run(Command::new("dpkg-deb").arg("--contents").arg(&deb)));
    let entries: Vec<(&str, &str)> = contents
        .lines()
        .filter_map(|l| {
            let mode = l.split_whitespace().next()?;
            let path = l.split_whitespace().nth(5)?;
            Some((mode, path.trim_start_matches('.')))
        })
        .collect();
    let paths: BTreeSet<&str> = entries.iter().map(|(_, p)| *p).collect();
    let mode_of = |p: &str| entries.iter().find(|(_, q)| *q == p).map(|(m, _)| *m);
    assert_eq!(
        mode_of("/usr/bin/omnipilot"),
        Some("-rwxr-xr-x"),
        "{contents}"
    );
    let unit = "/usr/lib/systemd/system/omnipilot.service";
    for p in [
        "/etc/omnipilot/behavior.toml",
        unit,
        "/usr/lib/udev/rules.d/70-omnipilot.rules",
        "/usr/share/omnipilot/calib/README.md",
        "/usr/share/omnipilot/calib/sim_omni_640x480/calib_results.txt",
        "/usr/share/omnipilot/calib/sim_omni_640x480/rig.toml",
        "/usr/share/doc/omnipilot/README.md",
        "/usr/share/doc/omnipilot/copyright",
    ] {
        assert!(paths.contains(p), "{p} not in the package:\n{contents}");
        if p != "/usr/bin/omnipilot" {
            assert_eq!(mode_of(p), Some("-rw-r--r--"), "{p}");
        }
    }
    for dir in ["models", "worlds"] {
        for f in files_in(dir) {
            let p = format!("/usr/share/omnipilot/{dir}/{f}");
            assert!(paths.contains(p.as_str()), "{p} not in the package");
        }
    }

    // Maintainer scripts: the user and groups, the unit registered but not enabled.
    let control = tmp.path().join("control");
    run(Command::new("dpkg-deb").arg("-e").arg(&deb).arg(&control));
    let postinst = std::fs::read_to_string(control.join("postinst")).unwrap();
    assert!(postinst.contains("adduser --system --group"), "{postinst}");
    assert!(postinst.contains("adduser omnipilot dialout"), "{postinst}");
    assert_eq!(
        postinst.matches("deb-systemd-helper update-state").count(),
        1,
        "the systemd snippet once:\n{postinst}"
    );
    assert!(!postinst.contains("#DEBHELPER#"), "{postinst}");
    for script in ["postinst", "prerm", "postrm"] {
        run(Command::new("sh").arg("-n").arg(control.join(script)));
    }
    let prerm = std::fs::read_to_string(control.join("prerm")).unwrap();
    assert!(
        prerm.contains("deb-systemd-invoke stop omnipilot.service"),
        "{prerm}"
    );

    // Unpacked into a scratch root.
    let scratch = tmp.path().join("root");
    run(Command::new("dpkg").arg("-x").arg(&deb).arg(&scratch));
    // Every file's checksum as dpkg --verify will check it, and no file left out.
    let md5sums = std::fs::read_to_string(control.join("md5sums")).unwrap();
    let summed: BTreeSet<String> = md5sums
        .lines()
        .filter_map(|l| l.split_once("  ").map(|(_, p)| format!("/{p}")))
        .collect();
    let files: BTreeSet<String> = entries
        .iter()
        .filter(|(m, _)| m.starts_with('-'))
        .map(|(_, p)| p.to_string())
        .collect();
    assert_eq!(summed, files, "md5sums against the contents");
    run(Command::new("md5sum")
        .args(["--check", "--quiet", "--strict"])
        .arg(control.join("md5sums"))
        .current_dir(&scratch));
    let unit_text = std::fs::read_to_string(scratch.join(&unit[1..])).unwrap();
    assert!(
        unit_text
            .contains("ExecStart=/usr/bin/omnipilot run --config /etc/omnipilot/behavior.toml"),
        "{unit_text}"
    );
    for line in ["Restart=on-failure", "KillSignal=SIGTERM", "User=omnipilot"] {
        assert!(unit_text.lines().any(|l| l == line), "{line}:\n{unit_text}");
    }
    verify_unit(&scratch, unit);
    let rules =
        std::fs::read_to_string(scratch.join("usr/lib/udev/rules.d/70-omnipilot.rules")).unwrap();
    check_udev_rules(&rules);
    udevadm_test(&scratch.join("usr/lib/udev/rules.d"));

    // The unpacked binary, from the unpacked paths.
    let bin = scratch.join("usr/bin/omnipilot");
    let config = scratch.join("etc/omnipilot/behavior.toml");
    let out = tmp.path().join("out");
    let o = Command::new(&bin)
        .args(["doctor", "--robot", "sim", "--camera", "sim", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(out.join("doctor"))
        .output()
        .unwrap();
    let report = text(&o);
    assert!(
        o.status.success(),
        "{report}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(report.contains("all 9 checks passed"), "{report}");
    assert!(
        report.contains("usr/share/omnipilot/models/corridor_ann.json"),
        "{report}"
    );
    let o = Command::new(&bin)
        .args(["run", "--robot", "sim", "--camera", "sim", "--quiet"])
        .args(["--duration-s", "5", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(out.join("run"))
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}\n{}",
        text(&o),
        String::from_utf8_lossy(&o.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("run/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["behavior"], "robot", "{summary}");
    assert_eq!(summary["stop_reason"], "deadline", "{summary}");
    assert_eq!(summary["motors_disabled_on_exit"], true, "{summary}");
    assert!(summary["duration_s"].as_f64().unwrap() >= 4.5, "{summary}");
    assert!(out.join("run/run.mcap").is_file());
}

/// `systemd-analyze verify` of the unit in the scratch root: its syntax and values (a bad
/// one is a warning on stderr, which fails here too), its dependencies, and that the
/// executables it names exist there. The root gets this machine's systemd units beside ours
/// (`sysinit.target` and the rest, as systemd brings them on the robot PC).
fn verify_unit(scratch: &Path, unit: &str) {
    let units = scratch.join(&unit[1..]);
    let units = units.parent().unwrap();
    for host in ["/usr/lib/systemd/system", "/lib/systemd/system"] {
        for e in std::fs::read_dir(host).into_iter().flatten().flatten() {
            let to = units.join(e.file_name());
            if e.path().is_file() && !to.exists() {
                std::fs::copy(e.path(), to).unwrap();
            }
        }
    }
    let o = Command::new("systemd-analyze")
        .arg("verify")
        .arg(format!("--root={}", scratch.display()))
        .args(["--man=no", "--generators=no", "omnipilot.service"])
        .output()
        .expect("systemd-analyze (apt-get install systemd)");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "systemd-analyze verify: {stderr}");
    let ours: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("omnipilot.service"))
        .collect();
    assert!(ours.is_empty(), "systemd-analyze verify:\n{stderr}");
}

/// A parse of udev's rule syntax, stricter than udev (which skips a bad line with a log
/// message): comma-separated `KEY[{attr}] OP "value"` pairs; match keys with `==`/`!=`,
/// assignments with `=`/`+=`/`:=`; each rule makes one of our names with group access.
fn check_udev_rules(rules: &str) {
    const MATCH: &[&str] = &[
        "ACTION",
        "SUBSYSTEM",
        "SUBSYSTEMS",
        "KERNEL",
        "KERNELS",
        "ATTR",
        "ATTRS",
        "ENV",
        "DRIVERS",
    ];
    const ASSIGN: &[&str] = &["SYMLINK", "GROUP", "MODE", "TAG", "ENV"];
    let groups = std::fs::read_to_string("/etc/group").unwrap();
    let mut names = BTreeSet::new();
    for (n, line) in rules.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = |what: &str| format!("line {}: {what}: {line}", n + 1);
        let mut pairs = Vec::new();
        let mut rest = line;
        while !rest.is_empty() {
            let op_at = rest
                .find(['=', '!', '+', ':'])
                .unwrap_or_else(|| panic!("{}", at("no operator")));
            let key = &rest[..op_at];
            let after = &rest[op_at..];
            let op = ["==", "!=", "+=", ":=", "="]
                .into_iter()
                .find(|o| after.starts_with(o))
                .unwrap_or_else(|| panic!("{}", at("bad operator")));
            let value = after[op.len()..]
                .strip_prefix('"')
                .unwrap_or_else(|| panic!("{}", at("value not quoted")));
            let end = value
                .find('"')
                .unwrap_or_else(|| panic!("{}", at("unterminated value")));
            let (base, attr) = match key.split_once('{') {
                Some((b, a)) => {
                    assert!(a.ends_with('}'), "{}", at("bad {attribute}"));
                    (b, Some(&a[..a.len() - 1]))
                }
                None => (key, None),
            };
            let is_match = op == "==" || op == "!=";
            let known = if is_match { MATCH } else { ASSIGN };
            assert!(
                known.contains(&base),
                "{}",
                at(&format!("{key}{op} unknown"))
            );
            assert_eq!(
                attr.is_some(),
                ["ATTR", "ATTRS", "ENV"].contains(&base),
                "{}",
                at(key)
            );
            pairs.push((base, op, &value[..end]));
            rest = value[end + 1..].trim_start();
            if let Some(r) = rest.strip_prefix(',') {
                rest = r.trim_start();
                assert!(!rest.is_empty(), "{}", at("trailing comma"));
            } else {
                assert!(rest.is_empty(), "{}", at("pairs need a comma between them"));
            }
        }
        let get = |k: &str| {
            pairs
                .iter()
                .find(|(b, ..)| *b == k)
                .map(|(_, o, v)| (*o, *v))
        };
        assert!(
            pairs.iter().any(|(_, o, _)| *o == "==" || *o == "!="),
            "{}",
            at("no match key")
        );
        let (_, name) = get("SYMLINK").unwrap_or_else(|| panic!("{}", at("no SYMLINK")));
        let (_, group) = get("GROUP").unwrap_or_else(|| panic!("{}", at("no GROUP")));
        assert!(
            groups.lines().any(|l| l.starts_with(&format!("{group}:"))),
            "{}",
            at(&format!("group {group} is not a Debian group"))
        );
        assert_eq!(get("MODE"), Some(("=", "0660")), "{}", at("MODE"));
        let expected_group = match name {
            "pioneer" => "dialout",
            "omnicam" => "video",
            other => panic!("{}", at(&format!("name {other}"))),
        };
        assert_eq!(group, expected_group, "{}", at("group"));
        names.insert(name);
    }
    assert_eq!(
        names.into_iter().collect::<Vec<_>>(),
        ["omnicam", "pioneer"]
    );
}

/// udev's own parser: `udevadm test` reads every rules folder, /etc/udev/rules.d among
/// them, and names each line it cannot parse. Our rules go there in a private mount
/// namespace (the machine's own folder is not touched), tested on a device every machine
/// has.
fn udevadm_test(rules_dir: &Path) {
    // SAFETY: geteuid has no preconditions.
    let root_user = unsafe { libc::geteuid() } == 0;
    let unshare = Command::new("unshare")
        .args(["-m", "--propagation", "private", "true"])
        .output()
        .is_ok_and(|o| o.status.success());
    let udevadm = Command::new("udevadm").arg("--version").output().is_ok();
    if !(root_user && unshare && udevadm) {
        // The parse above stands alone; said so where the test output shows it.
        eprintln!(
            "udevadm test not run: needs root, unshare -m and udevadm (root {root_user}, \
             unshare {unshare}, udevadm {udevadm})"
        );
        return;
    }
    let script = format!(
        "mkdir -p /etc/udev/rules.d && mount --bind {} /etc/udev/rules.d && \
         udevadm test --action=add /sys/class/tty/tty0",
        rules_dir.display()
    );
    let o = Command::new("unshare")
        .args(["-m", "--propagation", "private", "sh", "-c", &script])
        .output()
        .unwrap();
    let log = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let read = "Reading rules file: /etc/udev/rules.d/70-omnipilot.rules";
    assert!(log.contains(read), "udevadm did not read the rules:\n{log}");
    let complaints: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("70-omnipilot.rules") && !l.contains(read))
        .collect();
    assert!(complaints.is_empty(), "udevadm test: {complaints:#?}");
}
