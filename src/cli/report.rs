//! What `eval` prints and writes, pair by pair and in total, the same whether
//! the pairs come from a run or from the `--json-out` files of its shards.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use mcstereo::eval::sparsification::Sparsification;
use mcstereo::eval::{bad_name, DatasetMetrics, ErrorCounts, Metrics, THRESHOLDS};
use mcstereo::message::cut_list;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::stage::Stage;
use super::stderr::errln;
use super::stdout::outln;

/// One pair's result, a line of `--json-out`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PairRecord {
    /// Position in the sorted list of all pairs (before sharding).
    pub index: usize,
    pub name: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub counts: Option<ErrorCounts>,
    /// Derived from `counts` by [`Report::add`], for readers of the file; not read back.
    #[serde(skip_serializing_if = "Option::is_none", skip_deserializing)]
    pub metrics: Option<Metrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sparsification: Option<Sparsification>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl PairRecord {
    pub fn scored(
        index: usize,
        name: String,
        counts: ErrorCounts,
        sparsification: Option<Sparsification>,
    ) -> Self {
        PairRecord {
            index,
            name,
            counts: Some(counts),
            metrics: None,
            sparsification,
            error: None,
        }
    }

    pub fn failed(index: usize, name: String, error: String) -> Self {
        PairRecord {
            index,
            name,
            counts: None,
            metrics: None,
            sparsification: None,
            error: Some(error),
        }
    }
}

/// The table on stdout, the totals, and the lines for `--json-out`.
pub struct Report {
    confidence: bool,
    /// Pairs in the whole (unsharded) list.
    listed: usize,
    total: DatasetMetrics,
    /// Sums of per-image AUC and optimal AUC, and the images they cover.
    auc: (f64, f64, u64),
    failed: Vec<String>,
    lines: Vec<String>,
    /// What the run was (see `eval::run_record`), for the totals line.
    run: Option<Value>,
}

impl Report {
    pub fn new(confidence: bool, listed: usize, run: Option<Value>) -> Result<Self> {
        let auc = if confidence { "   AUC  optAUC" } else { "" };
        let bad: String = THRESHOLDS
            .iter()
            .map(|&t| format!(" {:>7}", format!("{}%", bad_name(t))))
            .collect();
        outln!("{:<28} {:>8}{bad} {:>7}{auc}", "pair", "EPE", "D1%")?;
        Ok(Report {
            confidence,
            listed,
            total: DatasetMetrics::new(),
            auc: (0.0, 0.0, 0),
            failed: Vec::new(),
            lines: Vec::new(),
            run,
        })
    }

    /// Prints a pair's row (a failed pair goes to stderr and is left out of the totals).
    pub fn add(&mut self, mut record: PairRecord) -> Result<()> {
        record.metrics = record.counts.map(|c| c.metrics());
        self.lines.push(serde_json::to_string(&record)?);
        let Some(counts) = &record.counts else {
            let error = record.error.as_deref().unwrap_or("no result");
            errln!("error: {}: {error}", record.name)?;
            self.failed.push(record.name);
            return Ok(());
        };
        self.total.accumulate(counts);
        if let Some(s) = &record.sparsification {
            self.auc = (
                self.auc.0 + s.auc,
                self.auc.1 + s.optimal_auc,
                self.auc.2 + 1,
            );
        }
        let auc = record.sparsification.map(|s| (s.auc, s.optimal_auc));
        self.row(&record.name, &counts.metrics(), auc)
    }

    fn row(&self, name: &str, m: &Metrics, auc: Option<(f64, f64)>) -> Result<()> {
        let auc = match (self.confidence, auc) {
            (false, _) => String::new(),
            (true, Some((a, o))) => format!(" {a:>7.3} {o:>7.3}"),
            (true, None) => format!(" {:>7} {:>7}", "-", "-"),
        };
        let bad: String = m.bad.iter().map(|v| format!(" {v:>7.2}")).collect();
        outln!("{name:<28} {:>8.3}{bad} {:>7.2}{auc}", m.epe, m.d1_all)
    }

    /// Prints the means and the summary JSON line, writes `json_out`, and
    /// exits 1 if a pair failed.
    pub fn finish(self, json_out: Option<&Path>) -> Result<ExitCode> {
        let summary = self.total.summary();
        let (auc, optimal, n) = self.auc;
        let mean_auc = (n > 0).then(|| (auc / n as f64, optimal / n as f64));
        self.row("mean over images", &summary.per_image_mean, mean_auc)?;
        self.row("all pixels pooled", &summary.per_pixel, None)?;
        let mut totals = serde_json::to_value(summary)?;
        if let Value::Object(map) = &mut totals {
            if let Some((auc, optimal_auc)) = mean_auc {
                let s = json!({ "images": n, "auc": auc, "optimal_auc": optimal_auc });
                map.insert("sparsification".into(), s);
            }
            map.insert("failed".into(), json!(self.failed));
        }
        outln!("{totals}")?;
        if let Some(path) = json_out {
            let last = json!({ "totals": totals, "pairs_listed": self.listed, "run": self.run });
            let text: String = self
                .lines
                .iter()
                .chain([&last.to_string()])
                .map(|l| format!("{l}\n"))
                .collect();
            let mut stage = Stage::begin();
            let tmp = stage.temp(path)?;
            mcstereo::io::in_place(|| {
                mcstereo::io::write_atomic(&tmp, |w| {
                    std::io::Write::write_all(w, text.as_bytes())
                        .map_err(|e| mcstereo::Error::io(path, e))
                })
            })
            .map_err(|e| stage.name_output(e.into()))?;
            stage.commit()?;
        }
        if self.failed.is_empty() {
            return Ok(ExitCode::SUCCESS);
        }
        errln!(
            "{} of {} pairs failed: {}",
            self.failed.len(),
            self.failed.len() + self.total.images() as usize,
            cut_list(&self.failed, ", ")
        )?;
        Ok(ExitCode::FAILURE)
    }
}

/// The pair records of all shards' `--json-out` files in list order, the
/// size of the list and the run they record; refuses shards of different
/// runs (naming the field that differs), shards that overlap (naming the
/// pair) or that leave pairs out.
pub fn read_shards(files: &[PathBuf]) -> Result<(Vec<PairRecord>, usize, Option<Value>)> {
    let mut records = Vec::new();
    let mut listed = None;
    let mut run: Option<(Value, &PathBuf)> = None;
    let mut holder: HashMap<usize, &PathBuf> = HashMap::new();
    for file in files {
        let text =
            mcstereo::io::read_text(file, mcstereo::io::MAX_TEXT_BYTES).context("--merge")?;
        for (n, line) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let bad = || {
                format!(
                    "--merge {} line {}: not an `eval --json-out` line",
                    file.display(),
                    n + 1
                )
            };
            let value: Value = serde_json::from_str(line).with_context(bad)?;
            match value.get("pairs_listed") {
                Some(count) => {
                    let count = count.as_u64().with_context(bad)? as usize;
                    if listed.is_some_and(|l| l != count) {
                        bail!(
                            "--merge {}: from a run over {count} pairs, the others over {}",
                            file.display(),
                            listed.unwrap_or(0)
                        );
                    }
                    listed = Some(count);
                    let this = value.get("run").cloned().unwrap_or(Value::Null);
                    match &run {
                        Some((first, first_file)) => same_run(first, first_file, &this, file)?,
                        None => run = Some((this, file)),
                    }
                }
                None => {
                    let record = serde_json::from_value::<PairRecord>(value).with_context(bad)?;
                    if let Some(other) = holder.insert(record.index, file) {
                        bail!(
                            "--merge: pair {} ({}) is in both {} and {}: give every shard's file once",
                            record.index,
                            record.name,
                            other.display(),
                            file.display()
                        );
                    }
                    records.push(record);
                }
            }
        }
    }
    let listed = listed
        .context("--merge: no totals line: were these files written by `eval --json-out`?")?;
    records.sort_by_key(|r| r.index);
    let missing: Vec<String> = (0..listed)
        .filter(|i| !holder.contains_key(i))
        .map(|i| i.to_string())
        .collect();
    if !missing.is_empty() || records.len() != listed {
        bail!(
            "--merge: the shards hold {} results for {listed} pairs (missing pair indices: [{}]); give every shard's file once",
            records.len(),
            cut_list(&missing, ", ")
        );
    }
    Ok((
        records,
        listed,
        run.and_then(|(r, _)| (!r.is_null()).then_some(r)),
    ))
}

/// Refuses two shards whose recorded runs differ, naming the first field that does.
fn same_run(first: &Value, first_file: &Path, this: &Value, file: &Path) -> Result<()> {
    if first == this {
        return Ok(());
    }
    let field = |v: &Value, key: &str| v.get(key).cloned().unwrap_or(Value::Null);
    let mut keys: Vec<&String> = [first, this]
        .iter()
        .filter_map(|v| v.as_object())
        .flat_map(|m| m.keys())
        .collect();
    keys.sort();
    keys.dedup();
    let differs = keys
        .into_iter()
        .find(|k| field(first, k) != field(this, k))
        .map_or("the run record".to_string(), |k| {
            format!("{k} is {} there but {}", field(this, k), field(first, k))
        });
    bail!(
        "--merge {}: from another run than {}: {differs} in {}",
        file.display(),
        first_file.display(),
        first_file.display()
    )
}
