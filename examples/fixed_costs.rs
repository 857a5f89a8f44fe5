//! What a small frame pays besides arithmetic: candle's op dispatch and tensor
//! allocation, and rayon's wake-ups of the pool.
//!
//!     GLIBC_TUNABLES=glibc.malloc.mmap_threshold=1073741824 \
//!         cargo run --release --example fixed_costs [-- HEIGHT WIDTH ITERS THREADS]
//!
//! Defaults 128 256 32 2, the case-a checkpoint of the parity fixtures. Counts,
//! over one frame after a warm-up frame, the allocations of tensor size (at
//! least 256 bytes: a shape or stride vector is smaller; each candle op makes at
//! least one) and the calls of the tiered kernels; then times, on their own, a
//! candle op on a one-element tensor (dispatch, output allocation, no work) and
//! an empty parallel region of a pool of THREADS threads, back to back and after
//! the workers went to sleep. (The tunables are the binary's malloc settings.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};
use std::time::{Duration, Instant};

use mcstereo::candle::{DType, Device, Tensor};
use mcstereo::MCStereo;
use rayon::prelude::*;

/// Smaller blocks are a tensor's shape and strides, not its storage.
const TENSOR_SIZED: usize = 256;

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
static TENSOR_SIZED_ALLOCS: AtomicUsize = AtomicUsize::new(0);

fn counted(size: usize) {
    ALLOCS.fetch_add(1, Relaxed);
    if size >= TENSOR_SIZED {
        TENSOR_SIZED_ALLOCS.fetch_add(1, Relaxed);
    }
}

// SAFETY: every call goes to the system allocator unchanged; the counters are
// atomics that allocate nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        counted(layout.size());
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn arg(i: usize, default: usize) -> usize {
    std::env::args()
        .nth(i)
        .map_or(default, |a| a.parse().expect("a number"))
}

/// Median seconds of `runs` calls of `f`, each timed alone.
fn median_s(runs: usize, mut f: impl FnMut() -> Duration) -> f64 {
    let mut t: Vec<f64> = (0..runs).map(|_| f().as_secs_f64()).collect();
    t.sort_by(f64::total_cmp);
    t[runs / 2]
}

fn timed(f: impl FnOnce()) -> Duration {
    let start = Instant::now();
    f();
    start.elapsed()
}

fn main() -> mcstereo::Result<()> {
    let (h, w, iters, threads) = (arg(1, 128), arg(2, 256), arg(3, 32), arg(4, 2));
    let weights =
        mcstereo::testing::fixture(mcstereo::testing::parity_dir(), "case-a/checkpoint.pth")?;
    let model = MCStereo::builder().threads(threads).load(weights)?;
    let image = |offset: f64| -> mcstereo::Result<Tensor> {
        let t = Tensor::rand(0f32, 255f32, (1, 3, h, w), &Device::Cpu)?;
        Ok((t + offset)?.clamp(0f32, 255f32)?)
    };
    let (left, right) = (image(0.0)?, image(3.0)?);
    model.disparity(&left, &right, iters)?;
    mcstereo_kernels::isa::take_tally();
    let (all, sized) = (ALLOCS.load(Relaxed), TENSOR_SIZED_ALLOCS.load(Relaxed));
    let frame_s = timed(|| drop(model.disparity(&left, &right, iters))).as_secs_f64();
    let all = ALLOCS.load(Relaxed) - all;
    let sized = TENSOR_SIZED_ALLOCS.load(Relaxed) - sized;
    let kernel_calls: usize = mcstereo_kernels::isa::take_tally()
        .iter()
        .map(|t| t.2)
        .sum();
    println!("{h}x{w}, {iters} iterations, {threads} threads: frame {frame_s:.3} s");
    println!("per frame: {all} allocations, {sized} of them >= {TENSOR_SIZED} B; {kernel_calls} tiered kernel calls");

    let one = Tensor::ones(1, DType::F32, &Device::Cpu)?;
    let op_s = median_s(20_001, || timed(|| drop((&one + &one).unwrap())));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a pool");
    let region = || pool.install(|| (0..threads).into_par_iter().for_each(|_| {}));
    let hot_s = median_s(20_001, || timed(region));
    let cold_s = median_s(201, || {
        std::thread::sleep(Duration::from_millis(5));
        timed(region)
    });
    println!(
        "one-element add: {:.2} us; empty parallel region: {:.2} us back to back, {:.2} us after 5 ms asleep",
        op_s * 1e6,
        hot_s * 1e6,
        cold_s * 1e6
    );
    let dispatch = sized as f64 * op_s;
    println!(
        "dispatch and allocation at {sized} ops: {:.4} s ({:.2} % of the frame); \
         wake-ups at {kernel_calls} regions: {:.4} s ({:.2} %)",
        dispatch,
        100.0 * dispatch / frame_s,
        kernel_calls as f64 * cold_s,
        100.0 * kernel_calls as f64 * cold_s / frame_s
    );
    Ok(())
}
