//! Replay buffer memory and sampling speed at 64x64 pixels.
//!
//! Memory: fills a 100k-transition pixel buffer (episodes of 1000 steps) and prints the bytes
//! per stored transition, both as allocated (a counting global allocator) and as resident
//! (RSS growth from /proc/self/statm). Goal: at most 12.5 KB.
//!
//! Speed: times sampling a batch of 64 and 256 stacked transitions (9x64x64 u8 obs and next
//! obs) from that buffer into the batch buffers, and then into tch tensors, either copied
//! (`Tensor::from_slice`) or wrapped without a copy (`Tensor::from_blob`). Goal: under 2 ms
//! for 256 on one core.
//!
//! `from_slice` allocates two fresh 9.4 MB tensors per 256-batch; with glibc's default
//! malloc thresholds these may be mmapped and page-faulted in on every call, which can
//! triple that variant's time. Running with
//! `GLIBC_TUNABLES=glibc.malloc.mmap_threshold=67108864:glibc.malloc.trim_threshold=268435456`
//! shows the steady cost.
//!
//! Run: `cargo bench --bench replay` (quick: `cargo bench --bench replay -- --quick`).

use criterion::{BenchmarkId, Criterion};
use ddpg_pixels::replay::{Batch, Obs, ObsRef, ReplayBuffer, ReplayConfig, ReplayRng};
use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;
use tch::{Device, Kind, Tensor};

/// Counts live heap bytes.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_add(new_size, Ordering::Relaxed);
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Resident set size in bytes (4 KiB pages assumed).
fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    let pages: u64 = statm
        .split_whitespace()
        .nth(1)
        .and_then(|p| p.parse().ok())
        .unwrap_or(0);
    pages * 4096
}

const CAPACITY: usize = 100_000;
const EPISODE: usize = 1000;
const SIDE: usize = 64;

/// The bytes of a pixel batch's observations.
fn pixels(obs: &Obs) -> &[u8] {
    obs.pixels().expect("a pixel batch")
}

fn fill() -> ReplayBuffer {
    let cfg = ReplayConfig::pixels(CAPACITY, SIDE, SIDE, 1);
    let heap0 = LIVE.load(Ordering::Relaxed);
    let rss0 = rss_bytes();
    let mut buf = ReplayBuffer::new(cfg.clone()).expect("buffer fits");
    let mut frame = vec![0u8; 3 * SIDE * SIDE];
    let mut step = 0u64;
    // Slightly more than the capacity, so the ring has wrapped.
    while buf.total_slots_written() < (CAPACITY + CAPACITY / 10) as u64 {
        frame.fill(step as u8);
        buf.start_episode(ObsRef::Pixels(&frame)).unwrap();
        for t in 0..EPISODE {
            step += 1;
            frame
                .iter_mut()
                .enumerate()
                .for_each(|(i, p)| *p = (i as u64 + step) as u8);
            let last = t + 1 == EPISODE;
            buf.push(&[0.5], 1.0, 1.0, ObsRef::Pixels(&frame), last)
                .unwrap();
        }
    }
    let heap = LIVE.load(Ordering::Relaxed) - heap0;
    let rss = rss_bytes().saturating_sub(rss0);
    let n = buf.len() as f64;
    println!(
        "replay memory, {}x{} pixels, capacity {CAPACITY}, {} sampleable transitions:",
        SIDE,
        SIDE,
        buf.len()
    );
    println!(
        "  bytes_needed {:.1} B/transition (capacity), allocated {:.1} B/transition, RSS growth {:.1} B/transition (goal <= 12500)",
        ReplayBuffer::bytes_needed(&cfg) as f64 / CAPACITY as f64,
        heap as f64 / n,
        rss as f64 / n
    );
    buf
}

fn main() {
    tch::set_num_threads(1);
    let buf = fill();
    let mut c = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .configure_from_args();
    let cfg = buf.config().clone();
    let mut group = c.benchmark_group("replay_sample_64x64");
    for size in [64usize, 256] {
        let mut batch = Batch::new(&cfg, size);
        let mut rng = ReplayRng::new(0);
        group.bench_with_input(BenchmarkId::new("into_batch", size), &size, |b, _| {
            b.iter(|| {
                buf.sample(&mut rng, &mut batch).unwrap();
                black_box(&batch);
            })
        });
        let n = size as i64;
        let stack = (cfg.frame_stack * 3) as i64;
        let side = SIDE as i64;
        group.bench_with_input(BenchmarkId::new("into_tensors", size), &size, |b, _| {
            b.iter(|| {
                buf.sample(&mut rng, &mut batch).unwrap();
                let obs = Tensor::from_slice(pixels(&batch.obs)).view([n, stack, side, side]);
                let next = Tensor::from_slice(pixels(&batch.next_obs)).view([n, stack, side, side]);
                let action = Tensor::from_slice(&batch.action).view([n, 1]);
                let reward = Tensor::from_slice(&batch.reward);
                let discount = Tensor::from_slice(&batch.discount);
                (obs, next, action, reward, discount)
            })
        });
        // The alternative for the agent: wrap the pixel buffers without copying (the
        // tensors must be dropped, or copied to the GPU, before the batch is sampled again).
        group.bench_with_input(
            BenchmarkId::new("into_tensors_zero_copy", size),
            &size,
            |b, _| {
                b.iter(|| {
                    buf.sample(&mut rng, &mut batch).unwrap();
                    let dims = [n, stack, side, side];
                    // SAFETY: the tensors borrow `batch`'s buffers, which stay alive and
                    // unchanged until the tensors are dropped at the end of this iteration.
                    let (obs, next) = unsafe {
                        (
                            Tensor::from_blob(
                                pixels(&batch.obs).as_ptr(),
                                &dims,
                                &[],
                                Kind::Uint8,
                                Device::Cpu,
                            ),
                            Tensor::from_blob(
                                pixels(&batch.next_obs).as_ptr(),
                                &dims,
                                &[],
                                Kind::Uint8,
                                Device::Cpu,
                            ),
                        )
                    };
                    let action = Tensor::from_slice(&batch.action).view([n, 1]);
                    let reward = Tensor::from_slice(&batch.reward);
                    let discount = Tensor::from_slice(&batch.discount);
                    (obs, next, action, reward, discount)
                })
            },
        );
    }
    group.finish();
    c.final_summary();
}
