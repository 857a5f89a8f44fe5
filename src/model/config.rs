//! Model configuration. `Config::default()` is the released MC-Stereo model.

use std::ops::RangeInclusive;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::model::fnet_split::{FnetLayer, FnetSplit};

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
/// Each is a set of float64 layers ([`Precision::split`]). The default is
/// `split:conv1`: `conv1` alone in float64 (docs/parity.md, "Precision split,
/// layer by layer").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Precision {
    /// Every layer in float64: follows the original's float64 on every
    /// stable crop measured (see docs/parity.md, "Float64 features").
    F64,
    /// Faster; a few near-tied picks can go the other way (see docs/parity.md, "Precision").
    F32,
    /// `fnet` in f32, the volume formed from its output in f64: most of
    /// `F32`'s speed, with the costs the picks compare summed in f64.
    Mixed,
    /// The layers named in f64, the others in f32; `split:LAYER,...` (see
    /// docs/parity.md, "Precision split, layer by layer").
    Split(FnetSplit),
}

/// What a split's name starts with, before its comma-separated layers.
const SPLIT_PREFIX: &str = "split:";

/// The layers the default precision runs in float64: with `conv1` in
/// float64, fnet's error against the original is f64's (6.1e-7 against
/// 6.4e-7; 2.3e-6 all in float32), and it kept every pick of the parity
/// cases and the stable crops on AVX-512, AVX2 and NEON, where float32 lost
/// case-a on NEON (docs/parity.md, "Precision split, layer by layer").
pub const DEFAULT_F64_LAYERS: [FnetLayer; 1] = [FnetLayer::Conv1];

impl Default for Precision {
    fn default() -> Self {
        let split = DEFAULT_F64_LAYERS.iter();
        Precision::Split(split.fold(FnetSplit::NONE, |split, &layer| split.with(layer)))
    }
}

impl Precision {
    /// Every precision with a name of its own, in the order their names are listed.
    pub const ALL: [Precision; 3] = [Precision::F64, Precision::F32, Precision::Mixed];

    /// The one name of a precision in config.json, on the command line and
    /// in Python: `f64`, `f32`, `mixed` or `split:` and the float64 layers.
    pub fn name(self) -> String {
        match self {
            Precision::F64 => "f64".into(),
            Precision::F32 => "f32".into(),
            Precision::Mixed => "mixed".into(),
            Precision::Split(split) => format!("{SPLIT_PREFIX}{}", split.list()),
        }
    }

    /// The layers that compute in float64 on the CPU.
    pub fn split(self) -> FnetSplit {
        match self {
            Precision::F64 => FnetSplit::ALL,
            Precision::F32 => FnetSplit::NONE,
            Precision::Mixed => FnetSplit::NONE.with(FnetLayer::Volume),
            Precision::Split(split) => split,
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        if let Some(list) = s.strip_prefix(SPLIT_PREFIX) {
            return Ok(Precision::Split(FnetSplit::parse(list)?));
        }
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let names = Self::ALL.map(Precision::name).join(", ");
                Error::input(format!(
                    "precision must be one of {names} or {SPLIT_PREFIX}LAYER,..., got '{s}'"
                ))
            })
    }
}

impl TryFrom<String> for Precision {
    type Error = Error;

    fn try_from(name: String) -> Result<Self> {
        name.parse()
    }
}

impl From<Precision> for String {
    fn from(precision: Precision) -> Self {
        precision.name()
    }
}

/// The feature and context encoders, as the original's `--feature_extractor`
/// names them: `convnext` (timm ConvNeXt stages, the released models) or
/// `resnet` (RAFT-Stereo's `BasicEncoder` with instance norm for `fnet` and
/// `MultiBasicEncoder` with batch norm for `cnet`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FeatureExtractor {
    #[default]
    ConvNext,
    ResNet,
}

impl FeatureExtractor {
    /// The name the original's flag and config.json use.
    pub fn name(self) -> &'static str {
        match self {
            FeatureExtractor::ConvNext => "convnext",
            FeatureExtractor::ResNet => "resnet",
        }
    }
}

/// The range `max_disp` must lie in: at least 4 (one disparity value at
/// 1/4 resolution), at most 1024 (5x the released 192; the volume grows with it).
pub const MAX_DISP_RANGE: RangeInclusive<usize> = 4..=1024;
/// The fewest costs a pyramid level may hold: the lookup interpolates between two.
const MIN_LEVEL_COSTS: usize = 2;
/// The range of `peaks`, of each update block's `peaks` and of each
/// schedule row's `peaks_kept` (the released model uses 1 and 3).
pub const PEAKS_RANGE: RangeInclusive<usize> = 1..=16;
/// The range of every channel width (`hidden_dims`, `backbone_dims`; the
/// released model uses 128 and 256).
pub const WIDTH_RANGE: RangeInclusive<usize> = 1..=1024;
/// The range of `n_gru_layers`, as the original's update block allows.
pub const GRU_LEVELS_RANGE: RangeInclusive<usize> = 1..=3;
/// The range of `backbone_depths` (ConvNeXt blocks per stage; released: 3).
pub const DEPTH_RANGE: RangeInclusive<usize> = 1..=64;
/// The range of the lookup `radius` of update blocks and schedule rows
/// (released: 12, 4, 2; a window holds `2 * radius + 1` values).
pub const RADIUS_RANGE: RangeInclusive<usize> = 1..=64;
/// How many update blocks a config may have (released: 3).
pub const UPDATE_BLOCKS_RANGE: RangeInclusive<usize> = 1..=16;
/// How many schedule rows a config may have (released: 4).
pub const SCHEDULE_ROWS_RANGE: RangeInclusive<usize> = 1..=64;
/// The range of a schedule row's `first_iteration` (0-based; the released
/// model is run for 32 iterations, the command line accepts up to 1000).
pub const FIRST_ITERATION_RANGE: RangeInclusive<usize> = 0..=100_000;

/// Every field is checked against the range named on it by
/// [`Config::validate`] before anything is allocated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Largest disparity at full resolution; the volume holds `max_disp / 4`
    /// values. In [`MAX_DISP_RANGE`], and at least 16 with the 2 pyramid
    /// levels (each must hold 2 costs, see `check_pyramid`).
    pub max_disp: usize,
    /// Number of hypotheses taken from the initial volume (K). In
    /// [`PEAKS_RANGE`] and at most `max_disp / 4`.
    pub peaks: usize,
    /// Hidden state channels of the GRUs at 1/4, 1/8 and 1/16 resolution,
    /// each in [`WIDTH_RANGE`]: the original's `--hidden_dims` in reverse
    /// (it lists the 1/16 level first). Levels past `n_gru_layers` only
    /// shape GRU weights that the original builds and never runs.
    pub hidden_dims: [usize; 3],
    /// Number of GRU levels, in 1..=3: 1 runs gru08 alone, 2
    /// adds gru16 at 1/8, 3 (released) adds gru32 at 1/16.
    pub n_gru_layers: usize,
    /// log2 of the feature stride: 2 means 1/4 resolution, the only value the
    /// original's correlation volume (`max_disp // 4` values) supports.
    pub n_downsample: usize,
    /// The encoders; config.json files without it get ConvNeXt.
    #[serde(default)]
    pub feature_extractor: FeatureExtractor,
    /// Levels of the disparity-axis pyramid read by the lookup (only 2 is supported).
    pub corr_levels: usize,
    /// ConvNeXt stage widths ([`WIDTH_RANGE`]) and depths ([`DEPTH_RANGE`])
    /// of the two backbone stages kept (read by the ConvNeXt encoders only).
    pub backbone_dims: [usize; 2],
    pub backbone_depths: [usize; 2],
    /// [`UPDATE_BLOCKS_RANGE`] blocks, each with a radius in
    /// [`RADIUS_RANGE`] and peaks in [`PEAKS_RANGE`].
    pub update_blocks: Vec<UpdateBlockConfig>,
    /// The cascade: sorted by `first_iteration`, the first row starting at 0.
    /// Iterations past the last row keep the last row. [`SCHEDULE_ROWS_RANGE`]
    /// rows, `first_iteration` in [`FIRST_ITERATION_RANGE`].
    pub schedule: Vec<Stage>,
    /// Feature precision; config.json files without it get the default
    /// (`split:conv1`; f64 before 2026-12-24).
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
            feature_extractor: FeatureExtractor::ConvNext,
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
            feature_precision: Precision::default(),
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

    /// Checks every field against its range (the constants above), before
    /// anything is sized from them, then that the schedule is consistent:
    /// each stage runs an existing block with the radius and number of peaks
    /// that block was built for.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::input(format!("invalid config: {m}")));
        in_range("n_gru_layers", self.n_gru_layers, GRU_LEVELS_RANGE)?;
        if self.n_downsample != 2 {
            return bad(format!(
                "n_downsample = {} (only 2 is supported: the original's correlation volume \
                 holds max_disp // 4 values, so its features must be at 1/4)",
                self.n_downsample
            ));
        }
        if self.corr_levels != 2 {
            return bad(format!(
                "corr_levels = {} (only 2 is supported)",
                self.corr_levels
            ));
        }
        self.check_ranges()?;
        self.check_precision()?;
        self.check_pyramid()?;
        if self.volume_depth() < self.peaks {
            return bad(format!(
                "peaks = {} needs 1..={} (max_disp / {})",
                self.peaks,
                self.volume_depth(),
                self.factor()
            ));
        }
        self.check_schedule()
    }

    /// A split names only blocks the encoder has.
    fn check_precision(&self) -> Result<()> {
        let Precision::Split(split) = self.feature_precision else {
            return Ok(());
        };
        let depths = self.backbone_depths;
        if let Some(block) = split.missing_blocks(depths).first() {
            return Err(Error::input(format!(
                "invalid config: feature_precision names {}, but backbone_depths is {depths:?}",
                block.name()
            )));
        }
        Ok(())
    }

    /// The lookup interpolates between neighbouring costs of every pyramid
    /// level (`kernels::window_gather` divides by a level's length - 1), so
    /// each level must hold at least 2 costs; level l holds
    /// `max_disp / 4 >> l`, and the coarsest one decides.
    fn check_pyramid(&self) -> Result<()> {
        let coarsest = self.corr_levels - 1;
        let costs = self.volume_depth() >> coarsest;
        if costs >= MIN_LEVEL_COSTS {
            return Ok(());
        }
        let smallest = MIN_LEVEL_COSTS << coarsest << self.n_downsample;
        Err(Error::input(format!(
            "invalid config: max_disp = {} is too small: pyramid level {coarsest} holds \
             max_disp / {} / {} = {costs} costs, and the lookup interpolates between \
             at least {MIN_LEVEL_COSTS} at every level (max_disp must be at least {smallest})",
            self.max_disp,
            self.factor(),
            1 << coarsest,
        )))
    }

    /// Every number against the range documented on its field.
    fn check_ranges(&self) -> Result<()> {
        in_range("max_disp", self.max_disp, MAX_DISP_RANGE)?;
        in_range("peaks", self.peaks, PEAKS_RANGE)?;
        for (i, &n) in self.hidden_dims.iter().enumerate() {
            in_range(&format!("hidden_dims[{i}]"), n, WIDTH_RANGE)?;
        }
        for (i, &n) in self.backbone_dims.iter().enumerate() {
            in_range(&format!("backbone_dims[{i}]"), n, WIDTH_RANGE)?;
        }
        for (i, &n) in self.backbone_depths.iter().enumerate() {
            in_range(&format!("backbone_depths[{i}]"), n, DEPTH_RANGE)?;
        }
        let blocks = self.update_blocks.len();
        in_range("number of update_blocks", blocks, UPDATE_BLOCKS_RANGE)?;
        for (i, b) in self.update_blocks.iter().enumerate() {
            in_range(
                &format!("update_blocks[{i}].radius"),
                b.radius,
                RADIUS_RANGE,
            )?;
            in_range(&format!("update_blocks[{i}].peaks"), b.peaks, PEAKS_RANGE)?;
        }
        let rows = self.schedule.len();
        in_range("number of schedule rows", rows, SCHEDULE_ROWS_RANGE)?;
        for (i, s) in self.schedule.iter().enumerate() {
            let key = |field: &str| format!("schedule[{i}].{field}");
            in_range(
                &key("first_iteration"),
                s.first_iteration,
                FIRST_ITERATION_RANGE,
            )?;
            in_range(&key("radius"), s.radius, RADIUS_RANGE)?;
            in_range(&key("peaks_kept"), s.peaks_kept, PEAKS_RANGE)?;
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
            if s.peaks_kept > (2 * s.radius + 1) * peaks_in {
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

/// Refuses `value` outside `range`, naming the config key and the range.
fn in_range(key: &str, value: usize, range: RangeInclusive<usize>) -> Result<()> {
    if range.contains(&value) {
        return Ok(());
    }
    Err(Error::input(format!(
        "invalid config: {key} = {value} is outside {}..={}",
        range.start(),
        range.end()
    )))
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
    fn config_without_precision_loads_as_conv1_in_f64() {
        let mut json = serde_json::to_value(Config::default()).unwrap();
        json.as_object_mut().unwrap().remove("feature_precision");
        let cfg: Config = serde_json::from_value(json).unwrap();
        assert_eq!(cfg.feature_precision.name(), "split:conv1");
        assert_eq!(cfg.feature_precision, "split:conv1".parse().unwrap());
        assert_eq!("f32".parse::<Precision>().unwrap(), Precision::F32);
        assert!("f16".parse::<Precision>().is_err());
    }

    /// The names config.json, the CLI and Python use are the same three.
    #[test]
    fn precisions_parse_and_serialise_by_one_name() {
        for (name, precision) in [
            ("f64", Precision::F64),
            ("f32", Precision::F32),
            ("mixed", Precision::Mixed),
        ] {
            assert_eq!(name.parse::<Precision>().unwrap(), precision);
            assert_eq!(serde_json::to_value(precision).unwrap(), name);
        }
    }

    /// 16 is the smallest max_disp whose coarsest level holds 2 costs; 15
    /// holds 1 (15 / 4 / 2), and so do 12 to 14, which pass the range check.
    #[test]
    fn max_disp_that_the_pyramid_cannot_hold_is_refused_naming_the_rule() {
        for max_disp in [12, 15] {
            let e = validate_with("max_disp", max_disp.into())
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(&format!("max_disp = {max_disp} is too small")),
                "{e}"
            );
            assert!(
                e.contains("level 1 holds max_disp / 4 / 2 = 1 costs"),
                "{e}"
            );
            assert!(e.contains("must be at least 16"), "{e}");
        }
        validate_with("max_disp", 16.into()).unwrap();
    }

    /// The original's flags: 1 to 3 GRU levels, either extractor; files
    /// without `feature_extractor` are the released ConvNeXt ones.
    #[test]
    fn architecture_flags_are_checked_and_default_to_the_released_model() {
        use serde_json::json;
        for levels in [1, 2, 3] {
            validate_with("n_gru_layers", json!(levels)).unwrap();
        }
        for levels in [0, 4] {
            let e = validate_with("n_gru_layers", json!(levels)).unwrap_err();
            let says = format!("n_gru_layers = {levels} is outside 1..=3");
            assert!(e.to_string().contains(&says), "{e}");
        }
        let e = validate_with("n_downsample", json!(3))
            .unwrap_err()
            .to_string();
        assert!(e.contains("n_downsample = 3 (only 2 is supported"), "{e}");
        assert!(e.contains("max_disp // 4"), "{e}");
        validate_with("feature_extractor", json!("resnet")).unwrap();
        let mut json = serde_json::to_value(Config::default()).unwrap();
        json.as_object_mut().unwrap().remove("feature_extractor");
        let cfg: Config = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(cfg.feature_extractor, FeatureExtractor::ConvNext);
        json["feature_extractor"] = json!("vgg");
        let e = serde_json::from_value::<Config>(json)
            .unwrap_err()
            .to_string();
        assert!(e.contains("convnext") && e.contains("resnet"), "{e}");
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

    /// A JSON config with `key` set to `value`, parsed and validated.
    fn validate_with(key: &str, value: serde_json::Value) -> Result<()> {
        let mut json = serde_json::to_value(Config::default()).unwrap();
        json[key] = value;
        serde_json::from_value::<Config>(json).unwrap().validate()
    }

    #[test]
    fn every_field_out_of_range_is_refused_naming_key_and_range() {
        use serde_json::json;
        let cases = [
            (
                "max_disp",
                json!(u64::MAX),
                "max_disp = 18446744073709551615 is outside 4..=1024",
            ),
            (
                "max_disp",
                json!(1_000_000_000_000u64),
                "max_disp = 1000000000000 is outside 4..=1024",
            ),
            ("max_disp", json!(0), "max_disp = 0 is outside 4..=1024"),
            ("peaks", json!(17), "peaks = 17 is outside 1..=16"),
            ("peaks", json!(0), "peaks = 0 is outside 1..=16"),
            (
                "hidden_dims",
                json!([128, 4096, 128]),
                "hidden_dims[1] = 4096 is outside 1..=1024",
            ),
            (
                "backbone_dims",
                json!([128, 0]),
                "backbone_dims[1] = 0 is outside 1..=1024",
            ),
            (
                "backbone_depths",
                json!([1_000_000_000, 3]),
                "backbone_depths[0] = 1000000000 is outside 1..=64",
            ),
            (
                "update_blocks",
                json!([]),
                "number of update_blocks = 0 is outside 1..=16",
            ),
            (
                "update_blocks",
                json!([{"radius": 100000, "peaks": 3}]),
                "update_blocks[0].radius = 100000 is outside 1..=64",
            ),
            (
                "update_blocks",
                json!([{"radius": 12, "peaks": 99}]),
                "update_blocks[0].peaks = 99 is outside 1..=16",
            ),
            (
                "schedule",
                json!([]),
                "number of schedule rows = 0 is outside 1..=64",
            ),
            (
                "schedule",
                json!([{"first_iteration": 0, "radius": 12, "peaks_kept": 3, "update_block": 0},
                       {"first_iteration": u64::MAX, "radius": 4, "peaks_kept": 3, "update_block": 1}]),
                "schedule[1].first_iteration = 18446744073709551615 is outside 0..=100000",
            ),
            (
                "schedule",
                json!([{"first_iteration": 0, "radius": 1u64 << 40, "peaks_kept": 3, "update_block": 0}]),
                "schedule[0].radius = 1099511627776 is outside 1..=64",
            ),
            (
                "schedule",
                json!([{"first_iteration": 0, "radius": 12, "peaks_kept": 1000, "update_block": 0}]),
                "schedule[0].peaks_kept = 1000 is outside 1..=16",
            ),
        ];
        for (key, value, says) in cases {
            let e = validate_with(key, value.clone()).unwrap_err().to_string();
            assert!(e.contains(says), "{key} = {value}: {e}");
        }
        let rows: Vec<_> = (0..65)
            .map(
                |i| json!({"first_iteration": i, "radius": 12, "peaks_kept": 3, "update_block": 0}),
            )
            .collect();
        let e = validate_with("schedule", json!(rows))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("number of schedule rows = 65 is outside 1..=64"),
            "{e}"
        );
        // The edges of the ranges are accepted where the rest agrees.
        validate_with("max_disp", json!(1024)).unwrap();
        validate_with("backbone_depths", json!([64, 1])).unwrap();
        validate_with("hidden_dims", json!([1, 1024, 7])).unwrap();
    }
}
