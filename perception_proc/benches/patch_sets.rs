//! Cost of comparing two objects' patch sets (`patch_sets::object_similarity`), what a
//! retrieval ranking spends per demo and turn, against the row-by-row loop it replaced,
//! side by side on the same sets: thread CPU time, medians over the pairs, and the median of
//! the per-pair old/new ratios. The sets are random unit rows of the model's width, as many
//! as a crop's object patches (`PATCH_SET_ROWS`, default 120, the 16x16 crop's object about
//! half of it); `PATCH_SET_PAIRS` pairs (default 200). The two agree to 1e-4 on each pair.
//!
//! `cargo bench -p perception_proc --bench patch_sets`

use node::cpu_time::thread_cpu_ms;
use perception_proc::patch_sets::{object_similarity, pack_object};
use rand::{Rng, SeedableRng, rngs::StdRng};

/// Descriptor width of ViT-S/14.
const DIM: usize = 384;
/// Demos and turns of a ranking: 16 demos (the dev split's) at 12 turns.
const RANKING: usize = 16 * 12;

/// The upper median ([`node::stats::upper_median`]; 0 for no values).
fn median(xs: &[f64]) -> f64 {
    node::stats::upper_median(&mut xs.to_vec()).unwrap_or(0.0)
}

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// `n` random unit rows and a random unit gist, packed as an object's set.
fn object(rng: &mut StdRng, n: usize) -> Vec<f32> {
    let mut unit = || {
        let mut v: Vec<f32> = (0..DIM).map(|_| rng.random_range(-1.0..1.0)).collect();
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
        v
    };
    let gist = unit();
    let rows: Vec<f32> = (0..n).flat_map(|_| unit()).collect();
    pack_object(&gist, &rows)
}

/// The comparison as it was: each row's dot product with each row, one after another.
fn row_by_row(a: &[f32], b: &[f32]) -> f32 {
    let dot = |p: &[f32], q: &[f32]| p.iter().zip(q).map(|(x, y)| x * y).sum::<f32>();
    let (a, b) = (&a[1..], &b[1..]);
    let gist = dot(&a[..DIM], &b[..DIM]);
    let (ra, rb) = (&a[DIM..], &b[DIM..]);
    let (na, nb) = (ra.len() / DIM, rb.len() / DIM);
    let (mut ab, mut ba) = (vec![f32::MIN; na], vec![f32::MIN; nb]);
    for (i, p) in ra.chunks_exact(DIM).enumerate() {
        for (j, q) in rb.chunks_exact(DIM).enumerate() {
            let v = dot(p, q);
            ab[i] = ab[i].max(v);
            ba[j] = ba[j].max(v);
        }
    }
    let mean = |m: &[f32]| m.iter().sum::<f32>() / m.len() as f32;
    (gist + (mean(&ab) + mean(&ba)) / 2.0) / 2.0
}

fn main() {
    let rows = env("PATCH_SET_ROWS", 120);
    let pairs = env("PATCH_SET_PAIRS", 200);
    let mut rng = StdRng::seed_from_u64(7);
    let sets: Vec<(Vec<f32>, Vec<f32>)> = (0..pairs)
        .map(|_| (object(&mut rng, rows), object(&mut rng, rows)))
        .collect();
    let (mut old, mut new, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    let mut sink = 0.0f32;
    for (a, b) in &sets {
        let t0 = thread_cpu_ms();
        let was = row_by_row(a, b);
        let t1 = thread_cpu_ms();
        let now = object_similarity(a, b);
        let t2 = thread_cpu_ms();
        assert!((was - now).abs() < 1e-4, "row by row {was}, GEMM {now}");
        sink += now;
        old.push(t1 - t0);
        new.push(t2 - t1);
        ratios.push((t1 - t0) / (t2 - t1).max(1e-6));
    }
    let (o, n) = (median(&old), median(&new));
    println!(
        "object patch sets, {rows} x {DIM} rows each, {pairs} pairs (thread CPU time, medians)"
    );
    println!(
        "  row by row (before): {o:8.3} ms a pair, {:7.1} ms a ranking of {RANKING}",
        o * RANKING as f64
    );
    println!(
        "  one GEMM (now):      {n:8.3} ms a pair, {:7.1} ms a ranking of {RANKING}",
        n * RANKING as f64
    );
    println!(
        "  before / now: {:.1}x (median of per-pair ratios)",
        median(&ratios)
    );
    std::hint::black_box(sink);
}
