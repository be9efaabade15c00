//! Cost of one 48-byte allocate + free (iceoryx2's per-sample `Rc`) from the loop's block pool
//! versus the system allocator, single-threaded, as the loop does it. Prints medians.

use control_proc::block_pool::{self, BlockPool};
use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::time::Instant;

static POOL: BlockPool<System> = BlockPool::new(System);

const PAIRS: usize = 1000;
const ROUNDS: usize = 2000;

/// Median nanoseconds per allocate + free pair through `a`.
fn median_pair_ns(a: &dyn GlobalAlloc, layout: Layout) -> f64 {
    let mut per_round: Vec<f64> = (0..ROUNDS)
        .map(|_| {
            let t0 = Instant::now();
            for _ in 0..PAIRS {
                // SAFETY: a valid non-zero layout; the pointer is freed with it right away.
                unsafe {
                    let p = a.alloc(black_box(layout));
                    black_box(p).write(1);
                    a.dealloc(p, layout);
                }
            }
            t0.elapsed().as_nanos() as f64 / PAIRS as f64
        })
        .collect();
    per_round.sort_by(f64::total_cmp);
    per_round[ROUNDS / 2]
}

fn main() {
    let layout = Layout::from_size_align(48, 8).unwrap();
    POOL.prefault();
    block_pool::serve_this_thread(true);
    let pool = median_pair_ns(&POOL, layout);
    block_pool::serve_this_thread(false);
    let system = median_pair_ns(&System, layout);
    println!("48-byte alloc + free, median of {ROUNDS} rounds of {PAIRS}:");
    println!("  block pool  {pool:.1} ns");
    println!("  system      {system:.1} ns");
    println!("  ratio       {:.2} (system / pool)", system / pool);
    println!("  pool after: {}", POOL.stats());
}
