//! Which layers of the ConvNeXt `fnet` (and the correlation volume formed
//! from its output) compute in float64, as data: [`FnetSplit`] is the set of
//! float64 layers, and every [`Precision`](super::config::Precision) is one
//! such set. The layers are named as the checkpoint names them.

use crate::error::{Error, Result};

/// The most blocks a stage can name: `backbone_depths` is at most 64.
const MAX_BLOCKS: usize = 64;

/// One layer of `fnet`, or the volume. Each computes in its own dtype and
/// casts its input to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FnetLayer {
    /// `stem_0` (4x4 stride-4 conv) and `stem_1` (its LayerNorm).
    Stem,
    /// `stages_{stage}.blocks.{index}`: one ConvNeXt block.
    Block { stage: usize, index: usize },
    /// `stages_1.downsample`: LayerNorm and 2x2 stride-2 conv.
    Downsample,
    /// `deconv8_4`: the 1/8 features deconvolved to 1/4, normed, activated.
    Deconv8_4,
    /// `conv1`: the fusion of both, normed, activated: fnet's output.
    Conv1,
    /// The correlation sums of the volume.
    Volume,
}

/// The layers other than blocks, in their order in `fnet`, by name.
const NAMED: [(FnetLayer, &str); 5] = [
    (FnetLayer::Stem, "stem"),
    (FnetLayer::Downsample, "stages_1.downsample"),
    (FnetLayer::Deconv8_4, "deconv8_4"),
    (FnetLayer::Conv1, "conv1"),
    (FnetLayer::Volume, "volume"),
];

impl FnetLayer {
    /// The name as the checkpoint spells the layer's prefix (`volume` for the sums).
    pub fn name(self) -> String {
        match self {
            FnetLayer::Block { stage, index } => format!("stages_{stage}.blocks.{index}"),
            other => NAMED
                .iter()
                .find(|(layer, _)| *layer == other)
                .map(|(_, name)| name.to_string())
                .expect("every layer but a block is named"),
        }
    }

    /// Every layer of an encoder with `depths` blocks per stage, in order.
    pub fn all(depths: [usize; 2]) -> Vec<FnetLayer> {
        use FnetLayer::*;
        let blocks = |stage: usize| (0..depths[stage]).map(move |index| Block { stage, index });
        let mut layers = vec![Stem];
        layers.extend(blocks(0));
        layers.push(Downsample);
        layers.extend(blocks(1));
        layers.extend([Deconv8_4, Conv1, Volume]);
        layers
    }
}

impl std::str::FromStr for FnetLayer {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        if let Some((layer, _)) = NAMED.iter().find(|(_, name)| *name == s) {
            return Ok(*layer);
        }
        let block = |stage: usize| {
            let index = s.strip_prefix(&format!("stages_{stage}.blocks."))?;
            let index: usize = index.parse().ok()?;
            (index < MAX_BLOCKS).then_some(FnetLayer::Block { stage, index })
        };
        block(0).or_else(|| block(1)).ok_or_else(|| {
            let named = NAMED.map(|(_, name)| name).join(", ");
            Error::input(format!(
                "unknown fnet layer '{s}': the layers are {named}, \
                 stages_0.blocks.N and stages_1.blocks.N (N below {MAX_BLOCKS})"
            ))
        })
    }
}

/// A set of [`FnetLayer`]s: those that compute in float64.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FnetSplit {
    /// One bit per entry of `NAMED`.
    named: u8,
    /// One bit per block of each stage.
    blocks: [u64; 2],
}

impl FnetSplit {
    /// No layer in float64.
    pub const NONE: FnetSplit = FnetSplit {
        named: 0,
        blocks: [0; 2],
    };
    /// Every layer in float64, whatever the depths.
    pub const ALL: FnetSplit = FnetSplit {
        named: (1 << NAMED.len()) - 1,
        blocks: [u64::MAX; 2],
    };

    /// This set with `layer` added.
    pub fn with(mut self, layer: FnetLayer) -> Self {
        match layer {
            FnetLayer::Block { stage, index } => self.blocks[stage] |= 1 << index,
            other => self.named |= named_bit(other),
        }
        self
    }

    /// Whether `layer` computes in float64.
    pub fn is_f64(self, layer: FnetLayer) -> bool {
        match layer {
            FnetLayer::Block { stage, index } => self.blocks[stage] >> index & 1 == 1,
            other => self.named & named_bit(other) != 0,
        }
    }

    /// The float64 layers an encoder with `depths` blocks per stage has, in order.
    pub fn layers(self, depths: [usize; 2]) -> Vec<FnetLayer> {
        let all = FnetLayer::all(depths).into_iter();
        all.filter(|&layer| self.is_f64(layer)).collect()
    }

    /// The blocks named that an encoder with `depths` blocks per stage lacks.
    pub fn missing_blocks(self, depths: [usize; 2]) -> Vec<FnetLayer> {
        let beyond = |stage: usize| {
            (depths[stage]..MAX_BLOCKS)
                .map(move |index| FnetLayer::Block { stage, index })
                .filter(|&layer| self.is_f64(layer))
        };
        beyond(0).chain(beyond(1)).collect()
    }

    /// The set named by a comma-separated list of layer names (empty: none).
    pub fn parse(list: &str) -> Result<Self> {
        let mut names = list.split(',').filter(|name| !name.is_empty());
        names.try_fold(FnetSplit::NONE, |split, name| Ok(split.with(name.parse()?)))
    }

    /// The names of the layers in the set, comma-separated, in order (the
    /// blocks up to the most a config may have).
    pub fn list(self) -> String {
        let names = self
            .layers([MAX_BLOCKS; 2])
            .into_iter()
            .map(FnetLayer::name);
        names.collect::<Vec<_>>().join(",")
    }
}

fn named_bit(layer: FnetLayer) -> u8 {
    let i = NAMED.iter().position(|(l, _)| *l == layer);
    1 << i.expect("only blocks are unnamed")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_parse_back_to_the_same_set() {
        let released = [3, 3];
        let every = FnetLayer::all(released);
        assert_eq!(every.len(), 11);
        for layer in &every {
            let split = FnetSplit::NONE.with(*layer);
            assert_eq!(split.layers(released), vec![*layer]);
            assert_eq!(FnetSplit::parse(&split.list()).unwrap(), split);
        }
        let names: Vec<String> = every.iter().map(|l| l.name()).collect();
        let all = FnetSplit::parse(&names.join(",")).unwrap();
        assert_eq!(all.layers(released), every);
        assert_eq!(FnetSplit::ALL.layers(released), every);
        assert_eq!(FnetSplit::parse("").unwrap(), FnetSplit::NONE);
    }

    #[test]
    fn unknown_layers_are_refused_naming_the_layers() {
        for bad in ["stem_0", "stages_1.blocks.64", "stages_2.blocks.0", "conv2"] {
            let e = FnetSplit::parse(bad).unwrap_err().to_string();
            assert!(e.contains(&format!("unknown fnet layer '{bad}'")), "{e}");
            assert!(e.contains("deconv8_4"), "{e}");
        }
        let deep = FnetSplit::parse("stages_0.blocks.2,stages_1.blocks.5").unwrap();
        let missing = deep.missing_blocks([3, 3]);
        assert_eq!(missing, vec![FnetLayer::Block { stage: 1, index: 5 }]);
    }
}
