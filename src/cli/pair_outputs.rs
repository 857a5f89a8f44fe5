//! Every output of one pair, from the plan to the commit: this module
//! checks them in the plan, stages and commits them together
//! ([`super::stage`]), tells `--skip-existing` whether they are complete and
//! clears what dead runs left in their folders ([`super::leftovers`]).

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::extras;
use super::leftovers;
use super::output;
use super::plan::Plan;
use super::stage::Stage;

/// The disparity of a pair and its extras (`--confidence`, `--mask`,
/// `--depth`, `--ply`).
pub struct PairOutputs {
    pub disparity: PathBuf,
    pub extras: extras::Paths,
}

impl PairOutputs {
    pub fn all(&self) -> impl Iterator<Item = &PathBuf> {
        std::iter::once(&self.disparity).chain(self.extras.all())
    }

    /// Each output with the flag that asked for it.
    fn flagged(&self) -> impl Iterator<Item = (&'static str, &Path)> {
        std::iter::once(("--output", self.disparity.as_path())).chain(self.extras.flagged())
    }

    /// Puts every output into the plan, refusing a disparity whose extension
    /// names no format; `pair` names the pair in collision messages.
    pub fn plan(&self, plan: &mut Plan, pair: &str) -> Result<()> {
        output::map_format("--output", &self.disparity)?;
        for (flag, path) in self.flagged() {
            plan.output(flag, path, pair);
        }
        Ok(())
    }

    /// Whether a run wrote this pair whole: every output exists (a commit
    /// cut short leaves the disparity absent, see [`super::stage`]).
    pub fn complete(&self) -> bool {
        self.all().all(|p| p.is_file())
    }

    /// Runs `write` on the staged paths of the outputs, then commits them
    /// all or none; an error names the output, not its staged file. The
    /// library's writers write the staged files in place: the stage's
    /// renames are the only ones.
    pub fn write(&self, write: impl FnOnce(&PairOutputs) -> Result<()>) -> Result<()> {
        let mut stage = Stage::begin();
        let staged = PairOutputs {
            disparity: stage.temp(&self.disparity)?,
            extras: self.extras.try_map(|p| stage.temp(p))?,
        };
        mcstereo::io::in_place(|| write(&staged)).map_err(|e| stage.name_output(e))?;
        stage.commit()
    }
}

/// Removes what dead runs left in the folders these outputs go to, before
/// `--skip-existing` looks at them.
pub fn remove_leftovers<'a>(pairs: impl Iterator<Item = &'a PairOutputs>) {
    let mut folders: Vec<&Path> = pairs
        .flat_map(PairOutputs::all)
        .filter_map(|p| p.parent())
        .map(|p| {
            if p.as_os_str().is_empty() {
                Path::new(".")
            } else {
                p
            }
        })
        .collect();
    folders.sort();
    folders.dedup();
    for folder in folders {
        leftovers::remove_dead(folder);
    }
}
