//! Frame after frame, the model allocates its big buffers anew for every frame
//! (every op, ours or candle's, returns a tensor that owns a new buffer), but
//! no more of them, and no more bytes, than on the second frame: nothing piles
//! up from one frame to the next, and what the first frame builds once (the
//! transformed filters) is not built again. A counting global allocator sees
//! every allocation of this process.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

use mcstereo::candle::{Device, Tensor};
use mcstereo::MCStereo;

/// A "big buffer": a feature map or cost volume, not a shape or a small vector.
const BIG: usize = 1 << 20;

struct Counting;

static BIG_ALLOCS: AtomicUsize = AtomicUsize::new(0);
static BIG_BYTES: AtomicUsize = AtomicUsize::new(0);
static LIVE_BIG_BYTES: AtomicUsize = AtomicUsize::new(0);
static PEAK_LIVE_BIG_BYTES: AtomicUsize = AtomicUsize::new(0);

fn counted(size: usize) {
    if size >= BIG {
        BIG_ALLOCS.fetch_add(1, Relaxed);
        BIG_BYTES.fetch_add(size, Relaxed);
        let live = LIVE_BIG_BYTES.fetch_add(size, Relaxed) + size;
        PEAK_LIVE_BIG_BYTES.fetch_max(live, Relaxed);
    }
}

fn freed(size: usize) {
    if size >= BIG {
        LIVE_BIG_BYTES.fetch_sub(size, Relaxed);
    }
}

// SAFETY: every call goes to the system allocator unchanged; the counters are
// atomics that allocate nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        counted(layout.size());
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        counted(layout.size());
        System.alloc_zeroed(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        freed(layout.size());
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        freed(layout.size());
        counted(new_size);
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// What one frame allocated in big buffers.
#[derive(Debug, Clone, Copy)]
struct FrameAllocs {
    count: usize,
    bytes: usize,
    /// The most bytes of big buffers alive at once during the frame.
    peak_live: usize,
}

fn frame_allocs(model: &MCStereo, left: &Tensor, right: &Tensor, iters: usize) -> FrameAllocs {
    let (count, bytes) = (BIG_ALLOCS.load(Relaxed), BIG_BYTES.load(Relaxed));
    PEAK_LIVE_BIG_BYTES.store(LIVE_BIG_BYTES.load(Relaxed), Relaxed);
    model.disparity(left, right, iters).unwrap();
    FrameAllocs {
        count: BIG_ALLOCS.load(Relaxed) - count,
        bytes: BIG_BYTES.load(Relaxed) - bytes,
        peak_live: PEAK_LIVE_BIG_BYTES.load(Relaxed),
    }
}

#[test]
fn later_frames_allocate_no_more_big_buffers_than_the_second() {
    let model = MCStereo::builder()
        .threads(2)
        .load(common::fixture_path("case-a", "checkpoint.pth"))
        .unwrap();
    let pairs: Vec<(Tensor, Tensor)> = (0..6)
        .map(|i| {
            let image = |offset: f64| {
                let t = Tensor::rand(0f32, 255f32, (1, 3, 128, 256), &Device::Cpu).unwrap();
                (t + (offset + i as f64))
                    .unwrap()
                    .clamp(0f32, 255f32)
                    .unwrap()
            };
            (image(0.0), image(3.0))
        })
        .collect();
    let frames: Vec<FrameAllocs> = pairs
        .iter()
        .map(|(l, r)| frame_allocs(&model, l, r, 8))
        .collect();
    for (i, f) in frames.iter().enumerate() {
        println!("frame {}: {f:?}", i + 1);
    }
    let second = frames[1];
    // The filter transforms come with each convolution's first call and are
    // kept: a second frame that made them again would cost what the first did.
    assert!(
        second.bytes < frames[0].bytes,
        "frame 1: {:?}, frame 2: {second:?}",
        frames[0]
    );
    for (i, f) in frames.iter().enumerate().skip(2) {
        let frame = i + 1;
        assert!(
            f.count <= second.count,
            "frame {frame}: {f:?}, frame 2: {second:?}"
        );
        assert!(
            f.bytes <= second.bytes,
            "frame {frame}: {f:?}, frame 2: {second:?}"
        );
        // Big buffers alive at once, the model's own included: a cache that
        // grew with every frame would show here.
        assert!(
            f.peak_live <= second.peak_live,
            "frame {frame}: {f:?}, frame 2: {second:?}"
        );
    }
}
