//! Model configuration. `Config::default()` is the released MC-Stereo model.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// One row of the cascade schedule: from `first_iteration` on (0-based), look up
/// windows of `radius` around each hypothesis, run update block `update_block`,
/// and keep the best `peaks_kept` hypotheses for the next iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stage {
    pub first_iteration: usize,
    pub radius: usize,
    pub peaks_kept: usize,
    pub update_block: usize,
}

/// What one `update_block_{i}` was trained for: its lookup radius and the number
/// of hypotheses it reads. Its layer shapes follow from these.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpdateBlockConfig {
    pub radius: usize,
    pub peaks: usize,
}

/// The precision of the feature encoder `fnet` and the correlation volume on
/// the CPU (other devices always use f32). The rest of the network is f32.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Keeps every top-k pick of the parity cases (see README, "Float64 features").
    #[default]
    F64,
    /// Faster; a few near-tied picks can go the other way (see README).
    F32,
}

impl std::str::FromStr for Precision {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "f64" => Ok(Precision::F64),
            "f32" => Ok(Precision::F32),
            _ => Err(Error::input(format!(
                "precision must be f32 or f64, got '{s}'"
            ))),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Largest disparity at full resolution; the volume holds `max_disp / 4` values.
    pub max_disp: usize,
    /// Number of hypotheses taken from the initial volume (K).
    pub peaks: usize,
    /// Hidden state channels of the GRUs at 1/4, 1/8 and 1/16 resolution.
    pub hidden_dims: [usize; 3],
    /// Number of GRU levels (the released model uses all 3).
    pub n_gru_layers: usize,
    /// log2 of the feature stride: 2 means 1/4 resolution.
    pub n_downsample: usize,
    /// Levels of the disparity-axis pyramid read by the lookup.
    pub corr_levels: usize,
    /// ConvNeXt stage widths and depths of the two backbone stages kept.
    pub backbone_dims: [usize; 2],
    pub backbone_depths: [usize; 2],
    pub update_blocks: Vec<UpdateBlockConfig>,
    /// The cascade: sorted by `first_iteration`, the first row starting at 0.
    /// Iterations past the last row keep the last row.
    pub schedule: Vec<Stage>,
    /// Feature precision; config.json files without it get f64.
    #[serde(default)]
    pub feature_precision: Precision,
}

impl Default for Config {
    fn default() -> Self {
        let stage = |first_iteration, radius, peaks_kept, update_block| Stage {
            first_iteration,
            radius,
            peaks_kept,
            update_block,
        };
        Config {
            max_disp: 192,
            peaks: 3,
            hidden_dims: [128, 128, 128],
            n_gru_layers: 3,
            n_downsample: 2,
            corr_levels: 2,
            backbone_dims: [128, 256],
            backbone_depths: [3, 3],
            update_blocks: vec![
                UpdateBlockConfig {
                    radius: 12,
                    peaks: 3,
                },
                UpdateBlockConfig {
                    radius: 4,
                    peaks: 3,
                },
                UpdateBlockConfig {
                    radius: 2,
                    peaks: 1,
                },
            ],
            // Iteration 15 still runs block 1 on 3 peaks but keeps only 1 for block 2.
            schedule: vec![
                stage(0, 12, 3, 0),
                stage(6, 4, 3, 1),
                stage(15, 4, 1, 1),
                stage(16, 2, 1, 2),
            ],
            feature_precision: Precision::F64,
        }
    }
}

impl Config {
    /// Number of disparity values in the correlation volume (at feature resolution).
    pub fn volume_depth(&self) -> usize {
        self.max_disp >> self.n_downsample
    }

    /// The feature stride (4 for the released model).
    pub fn factor(&self) -> usize {
        1 << self.n_downsample
    }

    /// The stage that iteration `iteration` runs.
    pub fn stage(&self, iteration: usize) -> &Stage {
        self.schedule
            .iter()
            .rev()
            .find(|s| s.first_iteration <= iteration)
            .unwrap_or(&self.schedule[0])
    }

    /// Checks that the schedule is consistent: each stage runs an existing block
    /// with the radius and number of peaks that block was built for.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::input(format!("invalid config: {m}")));
        if self.n_gru_layers != 3 {
            return bad(format!(
                "n_gru_layers = {} (only 3 is supported)",
                self.n_gru_layers
            ));
        }
        if self.n_downsample != 2 {
            return bad(format!(
                "n_downsample = {} (only 2 is supported: features at 1/4)",
                self.n_downsample
            ));
        }
        if self.peaks == 0 || self.volume_depth() < self.peaks {
            return bad(format!(
                "peaks = {} needs 1..={} (max_disp / {})",
                self.peaks,
                self.volume_depth(),
                self.factor()
            ));
        }
        if self.corr_levels != 2 {
            return bad(format!(
                "corr_levels = {} (only 2 is supported)",
                self.corr_levels
            ));
        }
        self.check_widths()?;
        self.check_schedule()
    }

    /// Every layer needs at least one channel, every stage at least one block.
    fn check_widths(&self) -> Result<()> {
        let widths = self.hidden_dims.iter().chain(&self.backbone_dims);
        if widths.chain(&self.backbone_depths).any(|&n| n == 0) {
            return Err(Error::input(format!(
                "invalid config: hidden_dims {:?}, backbone_dims {:?} and backbone_depths {:?} must all be at least 1",
                self.hidden_dims, self.backbone_dims, self.backbone_depths
            )));
        }
        Ok(())
    }

    /// Each stage runs an existing block with the radius and peaks it was built for.
    fn check_schedule(&self) -> Result<()> {
        let bad = |m: String| Err(Error::input(format!("invalid config: {m}")));
        match self.schedule.first() {
            Some(s) if s.first_iteration == 0 => {}
            _ => return bad("the schedule must start with a stage at iteration 0".into()),
        }
        let mut peaks_in = self.peaks;
        let mut previous: Option<usize> = None;
        for (i, s) in self.schedule.iter().enumerate() {
            if previous.is_some_and(|p| s.first_iteration <= p) {
                return bad(format!("schedule row {i}: first_iteration must increase"));
            }
            let Some(block) = self.update_blocks.get(s.update_block) else {
                return bad(format!(
                    "schedule row {i}: update_block {} does not exist ({} blocks)",
                    s.update_block,
                    self.update_blocks.len()
                ));
            };
            if block.radius != s.radius || block.peaks != peaks_in {
                return bad(format!(
                    "schedule row {i}: update_block_{} expects radius {} and {} peaks, the schedule gives radius {} and {} peaks",
                    s.update_block, block.radius, block.peaks, s.radius, peaks_in
                ));
            }
            if s.peaks_kept == 0 || s.peaks_kept > (2 * s.radius + 1) * peaks_in {
                return bad(format!(
                    "schedule row {i}: peaks_kept = {} is out of range",
                    s.peaks_kept
                ));
            }
            peaks_in = s.peaks_kept;
            previous = Some(s.first_iteration);
        }
        // The last stage repeats, so it must consume what it keeps.
        let last = self.schedule.last().expect("checked non-empty above");
        if self.update_blocks[last.update_block].peaks != last.peaks_kept {
            return bad(format!(
                "the last schedule row keeps {} peaks but update_block_{} reads {}",
                last.peaks_kept, last.update_block, self.update_blocks[last.update_block].peaks
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_schedule_matches_the_paper() {
        let cfg = Config::default();
        cfg.validate().unwrap();
        let radius: Vec<usize> = (0..40).map(|i| cfg.stage(i).radius).collect();
        assert!(radius[..6].iter().all(|&r| r == 12));
        assert!(radius[6..16].iter().all(|&r| r == 4));
        assert!(radius[16..].iter().all(|&r| r == 2));
        assert_eq!(cfg.stage(14).peaks_kept, 3);
        assert_eq!(cfg.stage(15).peaks_kept, 1);
        assert_eq!(cfg.stage(15).update_block, 1);
        assert_eq!(cfg.stage(39).update_block, 2);
        assert_eq!(cfg.volume_depth(), 48);
    }

    #[test]
    fn config_without_precision_loads_as_f64() {
        let mut json = serde_json::to_value(Config::default()).unwrap();
        json.as_object_mut().unwrap().remove("feature_precision");
        let cfg: Config = serde_json::from_value(json).unwrap();
        assert_eq!(cfg.feature_precision, Precision::F64);
        assert_eq!("f32".parse::<Precision>().unwrap(), Precision::F32);
        assert!("f16".parse::<Precision>().is_err());
    }

    #[test]
    fn json_round_trip() {
        let cfg = Config::default();
        let text = serde_json::to_string(&cfg).unwrap();
        assert_eq!(serde_json::from_str::<Config>(&text).unwrap(), cfg);
    }

    #[test]
    fn schedule_that_disagrees_with_blocks_is_refused() {
        let mut cfg = Config::default();
        cfg.schedule[1].radius = 3;
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("update_block_1 expects radius 4"), "{e}");
        let mut cfg = Config::default();
        cfg.schedule.remove(2);
        assert!(cfg.validate().is_err());
        let mut cfg = Config::default();
        cfg.schedule[0].update_block = 7;
        assert!(cfg
            .validate()
            .unwrap_err()
            .to_string()
            .contains("does not exist"));
    }
}
