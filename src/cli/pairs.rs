//! Turning `--left` / `--right` (files, folders or globs) into stereo pairs.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// One side's inputs: a file, every image in a folder, or a glob, sorted by name.
pub fn expand(arg: &str, side: &str) -> Result<Vec<PathBuf>> {
    let path = Path::new(arg);
    let files = if path.is_dir() {
        let mut files = Vec::new();
        for entry in std::fs::read_dir(path)
            .with_context(|| format!("--{side} {arg}: cannot read the folder"))?
        {
            let p = entry
                .with_context(|| format!("--{side} {arg}: cannot read the folder"))?
                .path();
            if p.is_file() && mcstereo::io::is_input_image(&p) {
                files.push(p);
            }
        }
        files
    } else if path.exists() {
        vec![path.to_path_buf()]
    } else if arg.contains(['*', '?', '[']) {
        glob::glob(arg)
            .with_context(|| format!("--{side} {arg}: invalid glob pattern"))?
            .filter_map(|p| p.ok())
            .filter(|p| p.is_file())
            .collect()
    } else {
        bail!("--{side} {arg}: no such file or folder");
    };
    if files.is_empty() {
        bail!("--{side} {arg}: matches no images");
    }
    let mut files = files;
    files.sort();
    Ok(files)
}

/// Pairs left and right inputs by sorted name.
pub fn pair(left: &str, right: &str) -> Result<Vec<(PathBuf, PathBuf)>> {
    let (l, r) = (expand(left, "left")?, expand(right, "right")?);
    if l.len() != r.len() {
        bail!(
            "--left matches {} images but --right matches {}: they are paired by sorted name",
            l.len(),
            r.len()
        );
    }
    Ok(l.into_iter().zip(r).collect())
}

/// A `--pairs` list: one line of `columns` paths per pair, split as a shell
/// splits words (quotes and backslashes keep spaces in a path; a `#` that
/// starts a word comments out the rest of the line); the last `optional`
/// columns may be left out. Paths are relative to the list's folder.
pub fn read_list(list: &Path, columns: &[&str], optional: usize) -> Result<Vec<Vec<PathBuf>>> {
    let text = mcstereo::io::read_text(list, mcstereo::io::MAX_TEXT_BYTES).context("--pairs")?;
    let base = list.parent().unwrap_or(Path::new("."));
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let Some(fields) = shlex::split(line) else {
            bail!(
                "--pairs {} line {}: a quote is not closed (or the line ends in a backslash)",
                list.display(),
                n + 1
            );
        };
        if fields.is_empty() {
            continue; // blank, or only a comment
        }
        if !(columns.len() - optional..=columns.len()).contains(&fields.len()) {
            bail!(
                "--pairs {} line {}: expected {}",
                list.display(),
                n + 1,
                columns.join(" ")
            );
        }
        rows.push(fields.iter().map(|f| base.join(f)).collect());
    }
    if rows.is_empty() {
        bail!("--pairs {}: no pairs listed", list.display());
    }
    Ok(rows)
}
