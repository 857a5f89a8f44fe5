//! The weights of `convert/seeded_weights.py`, drawn again value for value
//! (its twin: keep the two in step), and the `.pth` the original writes of
//! them, for the variant fixtures whose checkpoints are too large to commit.

use std::path::Path;

use super::pickle::{crafted_dict, write_stored_zip, Crafted};

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

fn fnv1a64(text: &str) -> u64 {
    text.bytes().fold(0xCBF2_9CE4_8422_2325, |h, byte| {
        (h ^ u64::from(byte)).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

/// Value `i` (1-based) of the splitmix64 stream from `state`.
fn splitmix64(state: u64, i: u64) -> u64 {
    let z = state.wrapping_add(GOLDEN.wrapping_mul(i));
    let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `x` as float32, rounded to the nearest bfloat16 (ties to even).
fn bfloat16_exact(x: f64) -> f32 {
    let bits = (x as f32).to_bits();
    f32::from_bits(bits.wrapping_add(0x7FFF + ((bits >> 16) & 1)) & 0xFFFF_0000)
}

fn is_norm(key: &str) -> bool {
    let layer = key.rsplit_once('.').map_or(key, |(layer, _)| layer);
    layer.split('.').any(|part| part.starts_with("norm"))
        || ["stem_1", "stages_1.downsample.0", "downsample.1"]
            .iter()
            .any(|end| layer.ends_with(end))
}

/// (lo, hi) of the uniform draw of the tensor `key` of `shape`.
fn spread(key: &str, shape: &[usize]) -> (f64, f64) {
    let sqrt3 = 3f64.sqrt();
    let name = key.rsplit('.').next().unwrap_or(key);
    let (lo, hi) = match name {
        "running_var" => return (0.5, 2.0),
        "running_mean" => return (-0.2 * sqrt3, 0.2 * sqrt3),
        "gamma" => return (0.2, 1.0),
        "weight" if shape.len() == 1 && is_norm(key) => {
            return (1.0 - 0.2 * sqrt3, 1.0 + 0.2 * sqrt3)
        }
        "bias" => (-0.05 * sqrt3, 0.05 * sqrt3),
        _ => {
            let fan_in: usize = shape[1..].iter().product();
            let bound = 1.0 / (fan_in as f64).sqrt();
            (-bound, bound)
        }
    };
    if format!(".{key}").contains(".local_cost_head.conv2.") {
        (0.02 * lo, 0.02 * hi)
    } else {
        (lo, hi)
    }
}

/// The float32 tensor `key` (no `module.` prefix) of `shape`, drawn from `seed`.
pub fn draw(seed: u64, key: &str, shape: &[usize]) -> Vec<f32> {
    let state = seed ^ fnv1a64(key);
    let (lo, hi) = spread(key, shape);
    let n: usize = shape.iter().product();
    (1..=n as u64)
        .map(|i| {
            let u = (splitmix64(state, i) >> 11) as f64 * 2f64.powi(-53);
            bfloat16_exact(lo + (hi - lo) * u)
        })
        .collect()
}

/// One line of a `state_dict.txt` listing: `module.KEY (d0, d1) float32`.
pub struct Entry {
    pub key: String,
    pub shape: Vec<usize>,
    pub float: bool,
}

/// The entries of a `state_dict.txt` that `convert/dump_reference.py` wrote.
pub fn listing(text: &str) -> Vec<Entry> {
    text.lines()
        .map(|line| {
            let (key, rest) = line.split_once(' ').expect("KEY (SHAPE) DTYPE");
            let (shape, dtype) = rest.rsplit_once(' ').expect("KEY (SHAPE) DTYPE");
            let shape = shape
                .trim_matches(|c| c == '(' || c == ')')
                .split(',')
                .filter(|d| !d.trim().is_empty())
                .map(|d| d.trim().parse().expect("a dimension"))
                .collect();
            let float = match dtype {
                "float32" => true,
                "int64" => false,
                other => panic!("{key}: dtype {other}"),
            };
            Entry {
                key: key.to_owned(),
                shape,
                float,
            }
        })
        .collect()
}

/// Writes the `.pth` that `torch.save(nn.DataParallel(model).state_dict())`
/// writes of the original model seeded with `seed`: every key of `entries`,
/// a ResidualBlock's `norm3` holding its `downsample.1` (one module under two
/// names, the later one's draw), `num_batches_tracked` 0.
pub fn write_pth(path: &Path, entries: &[Entry], seed: u64) {
    let mut storages: Vec<(String, Vec<u8>)> = Vec::new();
    let shapes: Vec<Vec<i64>> = entries
        .iter()
        .map(|e| e.shape.iter().map(|&d| d as i64).collect())
        .collect();
    let strides: Vec<Vec<i64>> = entries
        .iter()
        .map(|e| {
            let mut stride = vec![1i64; e.shape.len()];
            for d in (0..e.shape.len().saturating_sub(1)).rev() {
                stride[d] = stride[d + 1] * e.shape[d + 1] as i64;
            }
            stride
        })
        .collect();
    for (i, e) in entries.iter().enumerate() {
        let bytes = if e.float {
            let key = e.key.strip_prefix("module.").unwrap_or(&e.key);
            let drawn_as = key.replace(".norm3.", ".downsample.1.");
            let values = draw(seed, &drawn_as, &e.shape);
            values.iter().flat_map(|v| v.to_le_bytes()).collect()
        } else {
            0i64.to_le_bytes().to_vec()
        };
        storages.push((i.to_string(), bytes));
    }
    let crafted: Vec<Crafted> = entries
        .iter()
        .enumerate()
        .map(|(i, e)| Crafted {
            name: &e.key,
            storage_class: if e.float {
                "FloatStorage"
            } else {
                "LongStorage"
            },
            storage_key: &storages[i].0,
            numel: e.shape.iter().product::<usize>() as i32,
            shape: &shapes[i],
            stride: &strides[i],
            ..Crafted::default()
        })
        .collect();
    let pickle = crafted_dict(&crafted);
    let names: Vec<String> = storages
        .iter()
        .map(|(k, _)| format!("archive/data/{k}"))
        .collect();
    let mut files: Vec<(&str, &[u8])> = vec![
        ("archive/data.pkl", &pickle),
        ("archive/byteorder", b"little"),
        ("archive/version", b"3\n"),
    ];
    files.extend(
        names
            .iter()
            .map(String::as_str)
            .zip(storages.iter().map(|(_, b)| b.as_slice())),
    );
    write_stored_zip(path, files);
}
