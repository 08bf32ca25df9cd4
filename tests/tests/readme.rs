//! The README is the newcomer's manual, so what it names must exist and run as written: every script, binary,
//! subcommand, example and repository path it names, and every flag it gives a script or subcommand (checked
//! against that command's own `--help`). The commands' help is cheap to run; training and evaluation are not,
//! and are run by the other tests.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use pipeline_tests::workspace_binary;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository")
        .to_path_buf()
}

fn readme() -> String {
    std::fs::read_to_string(repo_root().join("README.md")).expect("README.md is readable")
}

/// The lines of the README's fenced code blocks whose fence names a shell (or none).
fn shell_lines(text: &str) -> Vec<String> {
    let mut lines = Vec::new();
    let mut in_shell = None;
    for line in text.lines() {
        if let Some(info) = line.trim_start().strip_prefix("```") {
            in_shell = match in_shell {
                Some(_) => None,
                None => Some(matches!(info.trim(), "" | "sh" | "bash" | "console")),
            };
            continue;
        }
        if in_shell == Some(true) && !line.trim().is_empty() {
            lines.push(line.trim().to_string());
        }
    }
    lines
}

/// A command line without its trailing comment.
fn without_comment(line: &str) -> &str {
    line.split("  #").next().unwrap_or(line).trim()
}

/// The `--flags` a usage line gives, including those inside `[...]` optional groups.
fn flags(line: &str) -> BTreeSet<String> {
    line.split(|c: char| c.is_whitespace() || "[]|".contains(c))
        .filter_map(|word| {
            let flag = word.split('=').next()?;
            (flag.starts_with("--") && flag.len() > 2).then(|| flag.to_string())
        })
        .collect()
}

/// What `program args --help` prints (stdout and stderr together).
fn help_of(program: &Path, args: &[&str]) -> String {
    let output = Command::new(program)
        .args(args)
        .arg("--help")
        .current_dir(repo_root())
        .output()
        .unwrap_or_else(|e| panic!("{} {args:?} --help did not start: {e}", program.display()));
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// Checks one command line of the README; returns what is wrong with it.
fn check_command(line: &str) -> Vec<String> {
    let command = without_comment(line);
    let words: Vec<&str> = command.split_whitespace().collect();
    let Some(&first) = words.first() else {
        return Vec::new();
    };
    let mut problems = Vec::new();
    let (help, named) = if let Some(script) = first.strip_prefix("scripts/") {
        let path = repo_root().join("scripts").join(script);
        if !path.is_file() {
            return vec![format!("`{command}`: scripts/{script} does not exist")];
        }
        if script.ends_with(".sh") {
            (
                Some(help_of(Path::new("bash"), &[path.to_str().unwrap()])),
                first.to_string(),
            )
        } else {
            (None, first.to_string())
        }
    } else if let Some(binary) = first.strip_prefix("target/release/") {
        let subcommand: Vec<&str> = words
            .get(1)
            .filter(|w| !w.starts_with('-') && !w.starts_with('['))
            .into_iter()
            .copied()
            .collect();
        let path = workspace_binary(binary);
        let help = help_of(&path, &subcommand);
        if !subcommand.is_empty() && help.contains("unrecognized subcommand") {
            problems.push(format!(
                "`{command}`: {binary} has no subcommand {}",
                subcommand[0]
            ));
        }
        (Some(help), format!("{binary} {}", subcommand.join(" ")))
    } else if first == "python" || first == "python3" {
        if let Some(script) = words.get(1).filter(|w| w.ends_with(".py"))
            && !repo_root().join(script).is_file()
        {
            problems.push(format!("`{command}`: {script} does not exist"));
        }
        (None, String::new())
    } else if first == "cargo" {
        if let Some(i) = words.iter().position(|w| *w == "--example") {
            let package = words
                .iter()
                .position(|w| *w == "-p")
                .and_then(|p| words.get(p + 1))
                .expect("a cargo --example line names its package with -p");
            let example = words.get(i + 1).expect("--example NAME");
            let path = repo_root()
                .join(package)
                .join("examples")
                .join(format!("{example}.rs"));
            if !path.is_file() {
                problems.push(format!("`{command}`: no example {}", path.display()));
            }
        }
        (None, String::new())
    } else {
        (None, String::new())
    };
    if let Some(help) = help {
        let usage = command.split(" -- ").next().unwrap_or(command);
        for flag in flags(usage) {
            if !help.contains(&flag) {
                problems.push(format!(
                    "`{command}`: `{named} --help` does not know {flag}"
                ));
            }
        }
    }
    problems
}

/// Inline code spans that name a file or folder of the repository.
fn repository_paths(text: &str) -> BTreeSet<String> {
    const ROOTS: [&str; 11] = [
        "scripts/",
        "configs/",
        "docs/",
        "python/",
        "shared/",
        "sim-proc/",
        "actor-proc/",
        "learner-proc/",
        "bridge-proc/",
        "tests/",
        ".ci/",
    ];
    let mut paths = BTreeSet::new();
    for (i, span) in text.split('`').enumerate() {
        // Odd pieces are inside backticks; a fenced block's lines are checked as commands instead.
        if i % 2 == 0 || span.contains('\n') {
            continue;
        }
        let candidate = span.split_whitespace().next().unwrap_or("");
        if ROOTS.iter().any(|root| candidate.starts_with(root))
            && !candidate.contains(['<', '*', '{'])
        {
            paths.insert(candidate.trim_end_matches([',', '.', ':', ')']).to_string());
        }
    }
    paths
}

#[test]
fn every_command_and_flag_the_readme_names_exists() {
    let text = readme();
    let lines = shell_lines(&text);
    assert!(
        lines.iter().any(|l| l.starts_with("scripts/test.sh")),
        "the README's quick start names the test command"
    );
    let problems: Vec<String> = lines.iter().flat_map(|l| check_command(l)).collect();
    assert!(
        problems.is_empty(),
        "README commands that do not run as written:\n{}",
        problems.join("\n")
    );
}

#[test]
fn every_repository_path_the_readme_names_exists() {
    let missing: Vec<String> = repository_paths(&readme())
        .into_iter()
        .filter(|path| !repo_root().join(path).exists())
        .collect();
    assert!(
        missing.is_empty(),
        "the README names paths that do not exist: {missing:?}"
    );
}

#[test]
fn the_quick_start_is_two_commands_and_ci_runs_the_first() {
    let text = readme();
    let quick_start = text
        .split("## Quick start")
        .nth(1)
        .and_then(|rest| rest.split("```").nth(1))
        .expect("a Quick start section with a code block");
    let commands: Vec<&str> = quick_start
        .lines()
        .skip(1)
        .map(without_comment)
        .filter(|l| !l.is_empty())
        .collect();
    assert_eq!(
        commands,
        ["scripts/test.sh", "scripts/train.sh"],
        "the quick start"
    );
    let ci = std::fs::read_to_string(repo_root().join(".ci/run")).expect(".ci/run is readable");
    let ci_commands: Vec<&str> = ci
        .lines()
        .map(str::trim)
        .filter(|l| {
            !l.is_empty() && !l.starts_with('#') && !l.starts_with("set ") && !l.starts_with("cd ")
        })
        .collect();
    assert_eq!(
        ci_commands,
        ["exec bash scripts/test.sh"],
        "CI runs exactly the README's test command"
    );
}

#[test]
fn the_checks_catch_what_is_missing() {
    assert!(!check_command("scripts/no-such-script.sh --x").is_empty());
    assert!(!check_command("scripts/train.sh --no-such-flag N").is_empty());
    assert!(check_command("scripts/train.sh [--preset quick|paper] [--run-dir DIR]").is_empty());
    assert!(!check_command("python scripts/no_such.py").is_empty());
    assert_eq!(
        flags("x [--a N] [--b=1] --c|--d"),
        ["--a", "--b", "--c", "--d"].map(String::from).into()
    );
    assert!(repository_paths("see `docs/none.md` and `runs/<run>`").contains("docs/none.md"));
}
