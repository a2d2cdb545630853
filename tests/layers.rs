//! The crate's layers (see `src/lib.rs`): every `crate::…` path in a module names a module
//! of its own layer or a lower one. An edge that points up fails here with the file and the
//! line, so a cycle cannot creep back in.

use std::path::Path;

/// The layers from the bottom; modules of one layer may use each other.
const LAYERS: &[&[&str]] = &[
    &[
        "clock",
        "files",
        "mcap_read",
        "geom",
        "model_file",
        "motion",
        "plot",
        "progress",
        "secret",
        "scenario",
        "signals",
        "slot",
        "task",
        "threads",
    ],
    &["omni", "robot"],
    &["camera", "codec"],
    &["sim"],
    &["perception"],
    &["learn"],
    &["decide"],
    &["act"],
    &["config"],
    &["teleop"],
    &["runtime"],
    &["demo"],
    &["doctor", "eval", "train", "cli"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The top-level module a source file belongs to (`src/sim/world/toml.rs` → `sim`).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// Every `crate::NAME` on a line that is code (not a comment), with NAME the first path
/// segment; `crate::{a, b}` groups give each of their first segments.
fn crate_paths(line: &str) -> Vec<String> {
    let code = line.split("//").next().unwrap_or("");
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        let preceded_ok = i == 0
            || !rest[..i]
                .chars()
                .last()
                .is_some_and(|c| c.is_alphanumeric() || c == '_');
        if preceded_ok {
            if let Some(group) = after.strip_prefix('{') {
                let end = group.find('}').unwrap_or(group.len());
                for item in group[..end].split(',') {
                    let name: String = item
                        .trim()
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    if !name.is_empty() {
                        out.push(name);
                    }
                }
            } else {
                let name: String = after
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if !name.is_empty() {
                    out.push(name);
                }
            }
        }
        rest = after;
    }
    out
}

#[test]
fn crate_paths_are_read_from_uses_groups_and_inline_paths() {
    assert_eq!(crate_paths("use crate::sim::world::World;"), ["sim"]);
    assert_eq!(
        crate_paths("use crate::{geom::Pose2, motion::Command};"),
        ["geom", "motion"]
    );
    assert_eq!(
        crate_paths("    let w = crate::sim::world::World::load(p); // crate::eval"),
        ["sim"]
    );
    assert!(crate_paths("/// see [`crate::eval`]").is_empty());
    assert!(crate_paths("let x = mycrate::thing;").is_empty());
}

#[test]
fn every_module_uses_only_its_own_layer_and_those_below() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut upward = Vec::new();
    let mut unknown = Vec::new();
    for file in &files {
        let module = module_of(&src, file);
        if module == "lib" || module == "main" {
            continue;
        }
        let Some(own) = layer_of(&module) else {
            unknown.push(format!(
                "{}: module `{module}` is in no layer",
                file.display()
            ));
            continue;
        };
        let text = std::fs::read_to_string(file).unwrap();
        for (n, line) in text.lines().enumerate() {
            if line.trim_start().starts_with("//") {
                continue;
            }
            for used in crate_paths(line) {
                match layer_of(&used) {
                    Some(l) if l > own => upward.push(format!(
                        "{}:{}: `{module}` (layer {own}) uses `{used}` (layer {l})",
                        file.strip_prefix(&src).unwrap().display(),
                        n + 1
                    )),
                    Some(_) => {}
                    None => unknown.push(format!(
                        "{}:{}: `crate::{used}` is in no layer",
                        file.display(),
                        n + 1
                    )),
                }
            }
        }
    }
    assert!(
        unknown.is_empty(),
        "add these to LAYERS:\n{}",
        unknown.join("\n")
    );
    assert!(
        upward.is_empty(),
        "{} upward edges:\n{}",
        upward.len(),
        upward.join("\n")
    );
}

#[test]
fn lib_rs_lists_the_modules_in_layer_order() {
    let lib =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    let declared: Vec<String> = lib
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub mod "))
        .map(|l| l.split(';').next().unwrap().trim().to_string())
        .collect();
    let layers: Vec<usize> = declared
        .iter()
        .map(|m| layer_of(m).unwrap_or_else(|| panic!("`{m}` is in no layer")))
        .collect();
    assert!(
        layers.windows(2).all(|w| w[0] <= w[1]),
        "lib.rs order {declared:?} has layers {layers:?}"
    );
}
