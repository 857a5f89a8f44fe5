//! Issue 35, item 2: a pair's outputs are all or nothing. A failure at any
//! rename of the commit restores the previous files, a SIGKILL at any step
//! leaves no pair that `--skip-existing` takes for complete, dead runs'
//! temporaries go at the next run, and whatever the commit could not do is
//! refused in the plan, before the model loads, with one true line.
//!
//! The failures come from the binary's test seam `MCSTEREO_FAULT`
//! (`rename:N`, `kill:N`; src/cli/fault.rs).

mod common;

use std::collections::BTreeMap;
use std::os::unix::fs::MetadataExt;
use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Command, Output};

use common::bin::{assert_clean_failure, assert_ok, s};
use common::{case_b_pair, fixture_path};

/// The five outputs of one pair, and the flags that ask for them.
const NAMES: [&str; 5] = ["o.npy", "c.npy", "m.png", "z.npy", "p.ply"];
const FIVE: [&str; 15] = [
    "--output",
    "o.npy",
    "--confidence",
    "c.npy",
    "--lr-check",
    "--mask",
    "m.png",
    "--depth",
    "z.npy",
    "--ply",
    "p.ply",
    "--focal",
    "100",
    "--baseline",
    "3",
];

/// `mcstereo infer` in `dir` on its pair, one iteration, `weights`, the
/// `MCSTEREO_FAULT` value `fault` if any.
fn infer(dir: &Path, weights: &Path, extra: &[&str], fault: Option<&str>) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_mcstereo"));
    cmd.current_dir(dir)
        .args(["infer", "--weights", s(weights)]);
    cmd.args(["--left", "left.png", "--right", "right.png", "--iters", "1"]);
    cmd.args(extra).env_remove("MCSTEREO_FAULT");
    if let Some(fault) = fault {
        cmd.env("MCSTEREO_FAULT", fault);
    }
    cmd.output().expect("run mcstereo")
}

fn checkpoint() -> std::path::PathBuf {
    fixture_path("case-a", "checkpoint.pth")
}

/// Every entry under `dir` (relative name; a folder as None, a file as its bytes).
fn snapshot(dir: &Path) -> BTreeMap<String, Option<Vec<u8>>> {
    let mut all = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            let name = path
                .strip_prefix(dir)
                .unwrap()
                .to_string_lossy()
                .into_owned();
            if path.is_dir() && !path.is_symlink() {
                all.insert(name, None);
                stack.push(path);
            } else {
                all.insert(name, std::fs::read(&path).ok());
            }
        }
    }
    all
}

/// The bytes of the five outputs as a clean run writes them (in `dir/fresh`).
fn fresh_outputs(dir: &Path) -> Vec<Vec<u8>> {
    let fresh = dir.join("fresh");
    std::fs::create_dir(&fresh).unwrap();
    for side in ["left.png", "right.png"] {
        std::fs::copy(dir.join(side), fresh.join(side)).unwrap();
    }
    assert_ok(&infer(&fresh, &checkpoint(), &FIVE, None));
    let bytes = NAMES.map(|n| std::fs::read(fresh.join(n)).unwrap());
    std::fs::remove_dir_all(&fresh).unwrap();
    bytes.to_vec()
}

/// What one output of the pair holds now.
#[derive(Debug, PartialEq, Clone, Copy)]
enum Held {
    Previous,
    Fresh,
    Absent,
    Other,
}

fn held(dir: &Path, fresh: &[Vec<u8>]) -> Vec<Held> {
    NAMES
        .iter()
        .zip(fresh)
        .map(|(name, fresh)| match std::fs::read(dir.join(name)) {
            Err(_) => Held::Absent,
            Ok(b) if b == previous(name) => Held::Previous,
            Ok(b) if b == *fresh => Held::Fresh,
            Ok(_) => Held::Other,
        })
        .collect()
}

fn previous(name: &str) -> Vec<u8> {
    format!("the previous {name}").into_bytes()
}

/// Writes the previous version of `names`, removes the other outputs and
/// anything hidden.
fn set_previous(dir: &Path, names: &[&str]) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with('.') {
            std::fs::remove_dir_all(&path)
                .or_else(|_| std::fs::remove_file(&path))
                .unwrap();
        } else if NAMES.contains(&name.as_str()) {
            std::fs::remove_file(&path).unwrap();
        }
    }
    for name in names {
        std::fs::write(dir.join(name), previous(name)).unwrap();
    }
}

fn hidden(dir: &Path) -> Vec<String> {
    snapshot(dir)
        .into_keys()
        .filter(|n| n.starts_with('.'))
        .collect()
}

#[test]
fn a_failure_at_every_rename_restores_the_previous_files() {
    let dir = case_b_pair("outputs-rename");
    let fresh = fresh_outputs(&dir);
    let ck = checkpoint();
    // Three outputs with a previous file, two without: 3 moved aside, 5 placed.
    let before = ["o.npy", "c.npy", "z.npy"];
    for n in 1..=8 {
        set_previous(&dir, &before);
        let snap = snapshot(&dir);
        let out = infer(&dir, &ck, &FIVE, Some(&format!("rename:{n}")));
        assert_clean_failure(&out, "failure injected by MCSTEREO_FAULT");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains(".mcstereo"), "names a temporary: {stderr}");
        assert_eq!(snapshot(&dir), snap, "rename {n}: not rolled back");
        // The previous pair lacks two outputs: a rerun redoes all of it.
        assert_ok(&infer(
            &dir,
            &ck,
            &[&FIVE[..], &["--skip-existing"]].concat(),
            None,
        ));
        assert_eq!(held(&dir, &fresh), [Held::Fresh; 5], "after rename {n}");
        assert!(hidden(&dir).is_empty(), "{:?}", hidden(&dir));
    }
    // The 9th rename does not exist: the loop above failed every one.
    set_previous(&dir, &before);
    assert_ok(&infer(&dir, &ck, &FIVE, Some("rename:9")));
    assert_eq!(held(&dir, &fresh), [Held::Fresh; 5]);
}

#[test]
fn a_sigkill_at_every_step_leaves_no_mixed_pair_after_a_rerun() {
    let dir = case_b_pair("outputs-kill");
    let fresh = fresh_outputs(&dir);
    let ck = checkpoint();
    // Step 1: all written; then 5 moved aside and 5 placed, one step each.
    for n in 1..=11 {
        set_previous(&dir, &NAMES);
        let out = infer(&dir, &ck, &FIVE, Some(&format!("kill:{n}")));
        assert_eq!(out.status.signal(), Some(9), "kill:{n} {out:?}");
        let now = held(&dir, &fresh);
        match n {
            1 => assert_eq!(now, [Held::Previous; 5], "nothing renamed yet"),
            11 => assert_eq!(now, [Held::Fresh; 5], "every rename done"),
            // Mid-commit the disparity is absent: no rerun takes it as whole.
            _ => assert_eq!(now[0], Held::Absent, "kill:{n}: {now:?}"),
        }
        assert!(!hidden(&dir).is_empty(), "kill:{n} left no staging folder");
        let again = infer(&dir, &ck, &[&FIVE[..], &["--skip-existing"]].concat(), None);
        assert_ok(&again);
        let stderr = String::from_utf8_lossy(&again.stderr);
        let skipped = stderr.contains("skipped: every output exists");
        assert_eq!(skipped, n == 1 || n == 11, "kill:{n}: {stderr}");
        let want = if n == 1 { Held::Previous } else { Held::Fresh };
        assert_eq!(held(&dir, &fresh), [want; 5], "after kill:{n}");
        assert!(hidden(&dir).is_empty(), "kill:{n}: {:?}", hidden(&dir));
    }
    set_previous(&dir, &NAMES);
    assert_ok(&infer(&dir, &ck, &FIVE, Some("kill:12")));
}

#[test]
fn a_run_removes_dead_runs_temporaries_and_keeps_live_ones() {
    let dir = case_b_pair("outputs-leftovers");
    let dead = {
        let mut child = Command::new("true").spawn().unwrap();
        child.wait().unwrap();
        child.id()
    };
    let live = std::process::id();
    let dead_names = [
        format!(".mcstereo-{dead}-0"),
        format!(".mcstereo-{dead}-3.npy"),
        format!("..mcstereo-{dead}-3.npy.tmp-{dead}-4"),
    ];
    std::fs::create_dir(dir.join(&dead_names[0])).unwrap();
    std::fs::write(dir.join(&dead_names[0]).join("0.npy"), b"x").unwrap();
    for name in &dead_names[1..] {
        std::fs::write(dir.join(name), b"x").unwrap();
    }
    let live_name = format!(".mcstereo-{live}-0");
    std::fs::create_dir(dir.join(&live_name)).unwrap();
    let other = ".mcstereo-notes";
    std::fs::write(dir.join(other), b"not ours").unwrap();
    assert_ok(&infer(&dir, &checkpoint(), &["--output", "o.npy"], None));
    assert_eq!(hidden(&dir), [live_name, other.to_string()]);
}

/// Runs `infer` on the folder's pair with `extra`; see [`assert_refused`].
fn assert_refused_in_plan(dir: &Path, extra: &[&str], needle: &str) -> String {
    let pair = ["--left", "left.png", "--right", "right.png"];
    assert_refused(dir, &[&pair[..], extra].concat(), needle)
}

/// Runs `infer ARGS` in `dir` with weights that cannot be loaded, and asserts
/// a refusal naming `needle` that changed nothing in `dir`: it came from the
/// plan, as the weights would have failed otherwise.
fn assert_refused(dir: &Path, args: &[&str], needle: &str) -> String {
    std::fs::write(dir.join("junk.pth"), b"not a checkpoint").unwrap();
    let before = snapshot(dir);
    let out = Command::new(env!("CARGO_BIN_EXE_mcstereo"))
        .current_dir(dir)
        .args(["infer", "--weights", "junk.pth"])
        .args(args)
        .env_remove("MCSTEREO_FAULT")
        .output()
        .unwrap();
    assert_clean_failure(&out, needle);
    assert_eq!(snapshot(dir), before, "a refused run changed files");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn outputs_the_commit_could_not_place_are_refused_in_the_plan() {
    let dir = case_b_pair("outputs-refused");
    std::fs::create_dir(dir.join("c.npy")).unwrap();
    assert_refused_in_plan(
        &dir,
        &["--output", "o.npy", "--confidence", "c.npy"],
        "--confidence c.npy: this is a folder, not a file",
    );
    assert_refused_in_plan(
        &dir,
        &["--output", "c.npy"],
        "--output c.npy: this is a folder, not a file",
    );
    // In a batch, a left name of 251 bytes gives a `_conf` name of 256.
    for side in ["l", "r"] {
        std::fs::create_dir(dir.join(side)).unwrap();
        let name = format!("{}.png", "x".repeat(247));
        std::fs::copy(dir.join("left.png"), dir.join(side).join(name)).unwrap();
    }
    let batch = ["--left", "l", "--right", "r", "--output-dir", "out"];
    let long = [&batch[..], &["--confidence", "conf.npy"]].concat();
    assert_refused(&dir, &long, "is 256 bytes, over the 255");
    assert!(!dir.join("out").exists());
}

#[test]
fn another_user_s_file_in_a_sticky_folder_is_refused_in_the_plan() {
    let dir = case_b_pair("outputs-sticky");
    std::fs::write(dir.join("o_conf.npy"), b"root's").unwrap();
    let root = std::fs::metadata(dir.join("o_conf.npy")).unwrap().uid() == 0;
    assert!(
        root,
        "this test makes a file of another user: run it as root"
    );
    let mut mode = std::fs::metadata(dir.path()).unwrap().permissions();
    std::os::unix::fs::PermissionsExt::set_mode(&mut mode, 0o1777);
    std::fs::set_permissions(dir.path(), mode).unwrap();
    std::fs::write(dir.join("junk.pth"), b"not a checkpoint").unwrap();
    let before = snapshot(&dir);
    let out = Command::new("setpriv")
        .args(["--reuid=nobody", "--regid=nogroup", "--clear-groups"])
        .arg(env!("CARGO_BIN_EXE_mcstereo"))
        .current_dir(&dir)
        .args(["infer", "--weights", "junk.pth"])
        .args(["--left", "left.png", "--right", "right.png"])
        .args(["--output", "o.npy", "--confidence", "o_conf.npy"])
        .output()
        .expect("setpriv");
    assert_clean_failure(&out, "--confidence o_conf.npy: another user owns this file");
    assert_eq!(snapshot(&dir), before, "no o.npy, nothing else");
}

#[test]
fn output_path_messages_say_what_is_there() {
    let dir = case_b_pair("outputs-messages");
    assert_refused_in_plan(
        &dir,
        &["--output", "left.png/out.npy"],
        "left.png is a file, not a folder",
    );
    std::os::unix::fs::symlink("loop", dir.join("loop")).unwrap();
    let m = assert_refused_in_plan(
        &dir,
        &["--output-dir", "loop"],
        "--output-dir loop: loop is a symbolic link that cannot be followed",
    );
    assert!(m.contains("Too many levels of symbolic links"), "{m}");
    assert_refused_in_plan(
        &dir,
        &["--output-dir", "left.png/out"],
        "--output-dir left.png/out: left.png is a file, not a folder",
    );
}

/// A write that fails for want of room (here the file size limit, the
/// disk-full path without filling a disk) names the output, leaves nothing.
#[test]
fn a_full_disk_names_the_output_not_its_temporary() {
    let dir = case_b_pair("outputs-full");
    let before = snapshot(&dir);
    // SIGXFSZ ignored: a write past the limit fails with EFBIG instead.
    let out = Command::new("sh")
        .current_dir(&dir)
        .arg("-c")
        .arg("trap '' XFSZ; ulimit -f 16 && exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_mcstereo"))
        .args(["infer", "--weights", s(&checkpoint()), "--iters", "1"])
        .args([
            "--left",
            "left.png",
            "--right",
            "right.png",
            "--output",
            "o.npy",
        ])
        .output()
        .unwrap();
    assert_clean_failure(&out, "o.npy: File too large");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains(".mcstereo"), "names a temporary: {stderr}");
    assert_eq!(snapshot(&dir), before);
}

#[test]
fn a_batch_killed_mid_commit_redoes_only_the_cut_pair() {
    let dir = case_b_pair("outputs-batch-kill");
    for side in ["l", "r"] {
        std::fs::create_dir(dir.join(side)).unwrap();
        for name in ["a.png", "b.png", "c.png"] {
            std::fs::copy(dir.join("left.png"), dir.join(side).join(name)).unwrap();
        }
    }
    let run = |extra: &[&str], fault: Option<&str>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_mcstereo"));
        cmd.current_dir(&dir).env_remove("MCSTEREO_FAULT");
        cmd.args(["infer", "--weights", s(&checkpoint()), "--iters", "1"]);
        cmd.args(["--left", "l", "--right", "r", "--output-dir", "out"]);
        cmd.args(["--confidence", "conf.npy"]).args(extra);
        if let Some(fault) = fault {
            cmd.env("MCSTEREO_FAULT", fault);
        }
        cmd.output().unwrap()
    };
    // Pair a: steps 1-3 (written, 2 placed); pair b: step 4 written, step 5
    // its confidence placed, its disparity not.
    let out = run(&[], Some("kill:5"));
    assert_eq!(out.status.signal(), Some(9), "{out:?}");
    let outputs = dir.join("out");
    let exists = |n: &str| outputs.join(n).is_file();
    assert!(exists("a.npy") && exists("a_conf.npy") && exists("b_conf.npy"));
    assert!(!exists("b.npy") && !exists("c.npy"));
    let again = run(&["--skip-existing"], None);
    assert_ok(&again);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        stderr.contains("2 of 3 pairs written, 1 skipped"),
        "{stderr}"
    );
    let mut names: Vec<String> = snapshot(&outputs).into_keys().collect();
    names.sort();
    let want = [
        "a.npy",
        "a_conf.npy",
        "b.npy",
        "b_conf.npy",
        "c.npy",
        "c_conf.npy",
    ];
    assert_eq!(names, want, "every pair whole, no temporary");
}
