//! One build for every command: `cargo build --release --workspace --bins` (the scripts' build, `scripts/lib.sh`)
//! and every `cargo build -p X` / `cargo test -p X` / `cargo run -p X --example E` of the README must give each
//! registry crate the same features, or each rebuilds faer, gemm, rapier and dozens more after the other.
//!
//! Cargo unifies features over the packages a command selects, so a member built alone can get fewer features
//! of a dependency than the workspace build gives it. `workspace-hack/` pins the workspace's features of every
//! such crate for all members (regenerate it with `scripts/workspace-hack.py`). This test checks, with
//! `cargo tree` alone (nothing is compiled, a few seconds), that no member's build or tests resolve a crate with
//! other features than the whole workspace: then no selection of members does either, since a selection's
//! features are the union of its members'.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn cargo() -> Command {
    let mut c = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    c.current_dir(root());
    c
}

/// Registry crate ("name vX.Y.Z") -> the feature sets it is built with (one for the target, and one for the
/// build machine where build scripts or proc-macros use it with other features), from `cargo tree`.
fn tree(selection: &[&str], edges: &str) -> BTreeMap<String, BTreeSet<String>> {
    let out = cargo()
        .args([
            "tree", "--frozen", "--prefix", "none", "-f", "{p}|{f}", "-e",
        ])
        .arg(format!("features,{edges}"))
        .args(selection)
        .output()
        .expect("run cargo tree");
    assert!(
        out.status.success(),
        "cargo tree {selection:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut crates: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for line in String::from_utf8(out.stdout).unwrap().lines() {
        // Feature nodes ("serde feature \"std\"") have no '|'; workspace members name their path: "(/...)".
        let Some((package, features)) = line.split_once('|') else {
            continue;
        };
        if package.contains(" (") {
            continue;
        }
        let features = features.trim_end_matches(" (*)").trim().to_string();
        crates
            .entry(package.to_string())
            .or_default()
            .insert(features);
    }
    assert!(
        !crates.is_empty(),
        "cargo tree {selection:?} named no registry crate"
    );
    crates
}

fn members() -> Vec<String> {
    let out = cargo()
        .args(["metadata", "--no-deps", "--format-version", "1", "--frozen"])
        .output()
        .expect("run cargo metadata");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect()
}

/// Each way in which `got` builds a crate differently from `whole`, as one line naming the crate.
fn differences(
    what: &str,
    got: &BTreeMap<String, BTreeSet<String>>,
    whole: &BTreeMap<String, BTreeSet<String>>,
) -> Vec<String> {
    let mut found = Vec::new();
    for (krate, sets) in got {
        for features in sets {
            if !whole.get(krate).is_some_and(|w| w.contains(features)) {
                found.push(format!(
                    "`{what}` builds {krate} with features [{features}], the workspace build with {:?}",
                    whole.get(krate).map(|w| w.iter().collect::<Vec<_>>()).unwrap_or_default()
                ));
            }
        }
    }
    found
}

#[test]
fn every_member_resolves_the_features_of_the_workspace_build() {
    if !cfg!(all(
        target_arch = "x86_64",
        target_os = "linux",
        target_env = "gnu"
    )) {
        eprintln!("skipped: workspace-hack/ is generated for x86_64-unknown-linux-gnu only");
        return;
    }
    let whole = tree(&["--workspace"], "normal,build");
    let mut found = differences(
        "cargo test --workspace",
        &tree(&["--workspace"], "normal,build,dev"),
        &whole,
    );
    let members = members();
    assert!(members.len() >= 7, "members: {members:?}");
    // Not the hack crate itself: no command builds it alone.
    for m in members.iter().filter(|m| *m != "workspace-hack") {
        // `cargo build -p M` (libraries, binaries) and `cargo test -p M` / `cargo run -p M --example E`,
        // which add M's dev-dependencies.
        found.extend(differences(
            &format!("cargo build -p {m}"),
            &tree(&["-p", m], "normal,build"),
            &whole,
        ));
        found.extend(differences(
            &format!("cargo test -p {m}"),
            &tree(&["-p", m], "normal,build,dev"),
            &whole,
        ));
    }
    assert!(
        found.is_empty(),
        "these would rebuild dependencies that `cargo build --release --workspace --bins` built already; \
         run scripts/workspace-hack.py to bring workspace-hack/Cargo.toml up to date:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_commands_of_scripts_and_docs_select_packages_only() {
    // The check above covers any selection of members; `--features`, `--no-default-features`, a `--profile` or
    // a debug build in a script or a README command would build the dependencies once more, and a `cargo build`
    // in a script other than build_release of scripts/lib.sh would not be the shared one.
    let mut files = vec![root().join("README.md")];
    for dir in ["docs", "scripts"] {
        for entry in std::fs::read_dir(root().join(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "md" || e == "sh") {
                files.push(path);
            }
        }
    }
    let mut found = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let name = file.strip_prefix(root()).unwrap().display().to_string();
        for (n, line) in text.lines().enumerate() {
            for (at, _) in line.match_indices("cargo ") {
                // Up to the end of the inline code or of the command line, without the program's arguments.
                let command = line[at..]
                    .split('`')
                    .next()
                    .unwrap()
                    .split(" -- ")
                    .next()
                    .unwrap();
                let sub = command.split_whitespace().nth(1).unwrap_or("");
                if !["build", "test", "run", "bench"].contains(&sub) {
                    continue;
                }
                if [
                    "--features",
                    "--all-features",
                    "--no-default-features",
                    "--profile",
                    "--target ",
                ]
                .iter()
                .any(|flag| command.contains(flag))
                {
                    found.push(format!("{name}:{}: {command}", n + 1));
                }
                if !command.contains("--release") {
                    found.push(format!(
                        "{name}:{}: {command}: not the release build",
                        n + 1
                    ));
                }
                if name.starts_with("scripts/") && name != "scripts/lib.sh" && sub == "build" {
                    found.push(format!(
                        "{name}:{}: builds with its own command, not build_release of lib.sh",
                        n + 1
                    ));
                }
            }
        }
    }
    assert!(
        found.is_empty(),
        "commands that would not share the one build:\n{}",
        found.join("\n")
    );
}
