//! The device nodes a robot PC gets wrong: the robot's serial port and the camera. Each is
//! probed the way a run opens it — read-write, without becoming the controlling terminal,
//! without waiting for a modem line — and the open's own error says what is wrong: no such
//! node (nothing plugged in, or the udev rule did not name it), no permission (the node's
//! mode, its group, and whether you are in that group in this login), or busy (another
//! program holds it exclusively). Every verdict carries the command that fixes it.
//!
//! Names come from `/etc/passwd` and `/etc/group` (files, not NSS: a robot PC has local
//! accounts), numbers where a name is not found.

use std::fs::OpenOptions;
use std::io;
use std::os::unix::fs::{FileTypeExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The udev rules the package installs (`/dev/pioneer`, `/dev/omnicam`).
pub const UDEV_RULES: &str = "/usr/lib/udev/rules.d/70-omnipilot.rules";

/// Which device a probe is for: it decides the names in the fixes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceKind {
    /// The robot's serial port (USB-serial adapter or the PC's own port).
    Serial,
    /// A V4L2 camera.
    Camera,
}

impl DeviceKind {
    fn what(self) -> &'static str {
        match self {
            DeviceKind::Serial => "serial port",
            DeviceKind::Camera => "camera",
        }
    }

    /// The group Debian gives this kind of device (and the udev rule keeps).
    pub fn usual_group(self) -> &'static str {
        match self {
            DeviceKind::Serial => "dialout",
            DeviceKind::Camera => "video",
        }
    }
}

/// A device node that opened read-write.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceOk {
    /// What the path points to, when it is a link (`/dev/pioneer` → `/dev/ttyUSB0`).
    pub target: Option<PathBuf>,
    pub mode: String,
    pub owner: String,
    pub group: String,
}

impl DeviceOk {
    pub fn describe(&self, path: &Path) -> String {
        let link = self
            .target
            .as_ref()
            .map(|t| format!(" → {}", t.display()))
            .unwrap_or_default();
        format!(
            "{}{link}: {} {}:{}, opens read-write",
            path.display(),
            self.mode,
            self.owner,
            self.group
        )
    }
}

/// Why a device node did not open, with the fix.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceProblem {
    pub detail: String,
    pub fix: String,
}

/// Probes `path`: it exists, is a character device, and opens read-write for this process.
/// When it does not exist, the fix names the nodes of its kind that do ([`candidates`]).
pub fn probe(path: &Path, kind: DeviceKind) -> Result<DeviceOk, DeviceProblem> {
    let shown = path.display();
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            return Err(DeviceProblem {
                detail: format!("{shown} does not exist"),
                fix: missing_fix(path, kind, &candidates(kind)),
            })
        }
        Err(e) => {
            return Err(DeviceProblem {
                detail: format!("{shown}: {e}"),
                fix: format!(
                    "a folder on the way to {shown} is not readable for you: ls -ld {}",
                    path.parent().unwrap_or(Path::new("/")).display()
                ),
            })
        }
    };
    if !meta.file_type().is_char_device() {
        return Err(DeviceProblem {
            detail: format!("{shown} is not a device node (a file or a folder)"),
            fix: format!(
                "name the {} itself, e.g. {}",
                kind.what(),
                match kind {
                    DeviceKind::Serial => "serial:/dev/pioneer or serial:/dev/ttyUSB0",
                    DeviceKind::Camera => "v4l:/dev/omnicam or v4l:/dev/video0",
                }
            ),
        });
    }
    let mode = mode_string(meta.permissions().mode());
    let owner = user_name(meta.uid());
    let group = group_name(meta.gid());
    let target = std::fs::canonicalize(path).ok().filter(|t| t != path);
    // O_NOCTTY: a doctor must not become the port's controlling terminal; O_NONBLOCK: a
    // serial open would otherwise wait for carrier on a modem-controlled line.
    let opened = OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
        .open(path);
    match opened {
        Ok(file) => {
            use std::os::fd::AsRawFd;
            // SAFETY: isatty only reads the open descriptor `file` holds.
            let tty = unsafe { libc::isatty(file.as_raw_fd()) } == 1;
            if kind == DeviceKind::Serial && !tty {
                return Err(DeviceProblem {
                    detail: format!(
                        "{shown} ({mode} {owner}:{group}) is a device but not a serial port"
                    ),
                    fix: "name the robot's serial port: serial:/dev/pioneer (the package's udev \
                          name), serial:/dev/ttyUSB0 or serial:/dev/ttyS0"
                        .into(),
                });
            }
            Ok(DeviceOk {
                target,
                mode,
                owner,
                group,
            })
        }
        Err(e) => {
            let detail = format!("{shown} ({mode} {owner}:{group}) does not open read-write: {e}");
            let fix = match e.raw_os_error() {
                Some(libc::EACCES) | Some(libc::EPERM) => {
                    permission_fix(path, kind, meta.mode(), meta.gid())
                }
                Some(libc::EBUSY) => busy_fix(path),
                Some(libc::ENXIO) | Some(libc::ENODEV) => format!(
                    "the node is there but no device answers behind it (unplugged while the \
                     node stayed?): unplug and plug in the {} again, then `dmesg | tail`",
                    kind.what()
                ),
                _ => format!("`dmesg | tail` shows what the kernel says about {shown}"),
            };
            Err(DeviceProblem { detail, fix })
        }
    }
}

/// The fix for a node that does not open for lack of permission.
fn permission_fix(path: &Path, kind: DeviceKind, mode: u32, gid: u32) -> String {
    let shown = path.display();
    let group = group_name(gid);
    let me = user_name(effective_uid());
    if mode & 0o060 != 0o060 {
        return format!(
            "its group {group} may not read and write it (mode {}): the udev rule {UDEV_RULES} \
             sets MODE=\"0660\" and GROUP=\"{}\"; apply it with `sudo udevadm trigger` (or \
             unplug and plug in again), or for now `sudo chmod 660 {shown}`",
            mode_string(mode),
            kind.usual_group()
        );
    }
    if listed_member(&group, &me) {
        format!(
            "you ({me}) are in group {group} in /etc/group but not in this login: log out and \
             in again (or run `newgrp {group}`)"
        )
    } else {
        format!(
            "you ({me}) are not in group {group}: `sudo usermod -aG {group} {me}`, then log out \
             and in again (the service's user omnipilot is in groups dialout and video)"
        )
    }
}

fn busy_fix(path: &Path) -> String {
    let shown = path.display();
    format!(
        "another program holds {shown}: is the service running (`systemctl status \
         omnipilot`; stop it with `sudo systemctl stop omnipilot`)? `sudo fuser -v {shown}` \
         names the holder (ModemManager probes new USB-serial adapters: `sudo systemctl \
         disable --now ModemManager` on a robot PC)"
    )
}

/// Another `omnipilot run` (the service, or one started by hand) that has `path` open: its
/// pid and command line. A run holds the robot's port with TIOCEXCL, which refuses other
/// opens with EBUSY — except to root, so a `sudo omnipilot doctor` would otherwise sync
/// (and, SYNC2 being CLOSE to an open robot, close) the robot under a running service.
/// Processes of other users are seen only by root, which is the case that needs it.
pub fn omnipilot_run_holding(path: &Path) -> Option<(u32, String)> {
    let target = std::fs::canonicalize(path).ok()?;
    let me = std::process::id();
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: u32 = e.file_name().to_str()?.parse().ok()?;
        if pid == me {
            return None;
        }
        let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let is_run = args
            .first()
            .and_then(|a| Path::new(a).file_name())
            .is_some_and(|n| n == "omnipilot")
            && args.get(1).is_some_and(|a| a == "run");
        if !is_run {
            return None;
        }
        let holds = std::fs::read_dir(e.path().join("fd"))
            .ok()?
            .flatten()
            .any(|fd| std::fs::read_link(fd.path()).is_ok_and(|l| l == target));
        holds.then(|| (pid, args.join(" ").trim().to_string()))
    })
}

/// The fix for a node that is not there, naming the nodes of its kind that are.
pub fn missing_fix(path: &Path, kind: DeviceKind, found: &[Candidate]) -> String {
    let shown = path.display();
    let rule = match kind {
        DeviceKind::Serial => "/dev/pioneer",
        DeviceKind::Camera => "/dev/omnicam",
    };
    if found.is_empty() {
        return match kind {
            DeviceKind::Serial => format!(
                "no serial port is there at all (no /dev/ttyUSB*, /dev/ttyACM*, /dev/serial/by-id): \
                 plug the robot's cable in (the USB-serial adapter, or the robot's HOST port); \
                 `dmesg | tail` shows whether the adapter was recognised. {rule} is made by \
                 {UDEV_RULES} for the usual adapters"
            ),
            DeviceKind::Camera => format!(
                "no V4L2 camera is there at all (no /dev/video*): plug the camera in; \
                 `dmesg | tail` shows whether it was recognised. {rule} is made by {UDEV_RULES}"
            ),
        };
    }
    let list: Vec<String> = found.iter().map(Candidate::describe).collect();
    let key = match kind {
        DeviceKind::Serial => "robot.connection = \"serial:…\"",
        DeviceKind::Camera => "camera.source = \"v4l:…\"",
    };
    format!(
        "{shown} is not there, but these are: {}. If one is the {}, name it in the config \
         ({key}), or give it the name {rule}: find its vendor and product ids with `udevadm \
         info -q property NODE | grep -E 'ID_VENDOR_ID|ID_MODEL_ID|ID_SERIAL='` and add a \
         line for them to a copy of {UDEV_RULES} in /etc/udev/rules.d/ (same file name), then \
         `sudo udevadm control --reload && sudo udevadm trigger`",
        list.join(", "),
        kind.what()
    )
}

/// A device node of a kind that exists, with its stable name if udev gave it one.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub node: PathBuf,
    pub by_id: Option<PathBuf>,
}

impl Candidate {
    fn describe(&self) -> String {
        match &self.by_id {
            Some(id) => format!("{} ({})", self.node.display(), id.display()),
            None => self.node.display().to_string(),
        }
    }
}

/// The nodes of `kind` under /dev: serial `ttyUSB*`/`ttyACM*` (with `/dev/serial/by-id`
/// names), cameras `video*` (with `/dev/v4l/by-id` names).
pub fn candidates(kind: DeviceKind) -> Vec<Candidate> {
    let (prefixes, by_id): (&[&str], &str) = match kind {
        DeviceKind::Serial => (&["ttyUSB", "ttyACM"], "/dev/serial/by-id"),
        DeviceKind::Camera => (&["video"], "/dev/v4l/by-id"),
    };
    let links: Vec<(PathBuf, PathBuf)> = std::fs::read_dir(by_id)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let p = e.path();
            std::fs::canonicalize(&p).ok().map(|t| (t, p))
        })
        .collect();
    let mut out: Vec<Candidate> = std::fs::read_dir("/dev")
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            let name = e.file_name();
            let name = name.to_string_lossy();
            prefixes.iter().any(|p| {
                name.strip_prefix(p)
                    .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
            })
        })
        .map(|e| {
            let node = e.path();
            let by_id = links
                .iter()
                .find(|(t, _)| *t == node)
                .map(|(_, l)| l.clone());
            Candidate { node, by_id }
        })
        .collect();
    out.sort_by(|a, b| a.node.cmp(&b.node));
    out
}

/// `crw-rw----` style.
pub fn mode_string(mode: u32) -> String {
    let bits = [
        (0o400, 'r'),
        (0o200, 'w'),
        (0o100, 'x'),
        (0o040, 'r'),
        (0o020, 'w'),
        (0o010, 'x'),
        (0o004, 'r'),
        (0o002, 'w'),
        (0o001, 'x'),
    ];
    bits.iter()
        .map(|&(b, c)| if mode & b != 0 { c } else { '-' })
        .collect()
}

/// The effective user id of this process.
fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The user name of `uid` from /etc/passwd, else the number.
pub fn user_name(uid: u32) -> String {
    name_in("/etc/passwd", uid).unwrap_or_else(|| uid.to_string())
}

/// The group name of `gid` from /etc/group, else the number.
pub fn group_name(gid: u32) -> String {
    name_in("/etc/group", gid).unwrap_or_else(|| gid.to_string())
}

/// The name of the entry with id `id` (third field) in a passwd-format file.
fn name_in(file: &str, id: u32) -> Option<String> {
    let text = std::fs::read_to_string(file).ok()?;
    text.lines().find_map(|l| {
        let mut f = l.split(':');
        let name = f.next()?;
        let _password = f.next()?;
        (f.next()?.parse::<u32>().ok()? == id).then(|| name.to_string())
    })
}

/// Whether /etc/group lists `user` as a member of `group`.
fn listed_member(group: &str, user: &str) -> bool {
    std::fs::read_to_string("/etc/group").is_ok_and(|text| {
        text.lines().any(|l| {
            let f: Vec<&str> = l.split(':').collect();
            f.len() == 4 && f[0] == group && f[3].split(',').any(|m| m == user)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_read_as_ls_prints_them() {
        assert_eq!(mode_string(0o660), "rw-rw----");
        assert_eq!(mode_string(0o620), "rw--w----");
        assert_eq!(mode_string(0o755), "rwxr-xr-x");
    }

    #[test]
    fn a_missing_node_names_the_ones_that_are_there() {
        let found = [Candidate {
            node: "/dev/ttyUSB0".into(),
            by_id: Some("/dev/serial/by-id/usb-FTDI_FT232R-if00-port0".into()),
        }];
        let fix = missing_fix(Path::new("/dev/pioneer"), DeviceKind::Serial, &found);
        assert!(
            fix.contains("/dev/ttyUSB0 (/dev/serial/by-id/usb-FTDI_FT232R"),
            "{fix}"
        );
        assert!(fix.contains("robot.connection"), "{fix}");
        let none = missing_fix(Path::new("/dev/pioneer"), DeviceKind::Serial, &[]);
        assert!(none.contains("plug the robot's cable in"), "{none}");
    }

    #[test]
    fn a_regular_file_is_not_a_device() {
        let p = probe(Path::new("/etc/passwd"), DeviceKind::Serial).unwrap_err();
        assert!(p.detail.contains("not a device node"), "{}", p.detail);
        // /dev/null opens read-write for everyone, and is no terminal.
        let p = probe(Path::new("/dev/null"), DeviceKind::Serial).unwrap_err();
        assert!(p.detail.contains("not a serial port"), "{}", p.detail);
    }
}
