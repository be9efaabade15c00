//! The standard normal: its quantile function, and the cheap near-Gaussian samplers the
//! hole field and the disparity noise draw from.

use rand::RngCore;
use rand::rngs::SmallRng;

/// A unit-variance, near-Gaussian sample from one 64-bit draw: the Irwin-Hall sum of four
/// 16-bit uniforms. Several times cheaper than an exact normal, and a sensor-noise model
/// does not need tails beyond 3.5 sigma.
#[inline]
pub(super) fn gaussian(rng: &mut SmallRng) -> f32 {
    gaussian_from(rng.next_u64())
}

/// [`gaussian`] of a draw `r` already made.
#[inline]
fn gaussian_from(r: u64) -> f32 {
    let sum = (r & 0xFFFF) + ((r >> 16) & 0xFFFF) + ((r >> 32) & 0xFFFF) + (r >> 48);
    // Mean 2 * 65535, variance 4/12 in units of 65536^2.
    (sum as f32 / 65536.0 - 2.0) * 3.0f32.sqrt()
}

/// A coarser unit-variance, near-Gaussian sample from 32 random bits (four bytes summed):
/// 1021 levels to ±3.45 sigma, plenty for a disparity error that is then rounded to steps
/// of 0.4 sigma; a 64-bit draw makes two. A loop can draw a row's worth first and then turn
/// them into samples without a dependency between pixels.
#[inline]
pub(super) fn gaussian_from_u32(r: u32) -> f32 {
    let sum = (r & 0xFF) + ((r >> 8) & 0xFF) + ((r >> 16) & 0xFF) + (r >> 24);
    // Mean 4 * 127.5, standard deviation sqrt(4 * (256^2 - 1) / 12).
    const SD: f32 = 147.801_22;
    (sum as f32 - 510.0) / SD
}

/// The standard normal quantile Φ⁻¹(p) (Acklam's rational approximation, relative error
/// below 1.2e-9); -inf for p <= 0 and +inf for p >= 1.
pub(super) fn normal_quantile(p: f64) -> f64 {
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    const LOW: f64 = 0.02425;
    if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}
