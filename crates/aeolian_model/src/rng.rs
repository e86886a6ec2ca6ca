//! Counter-based random numbers shared bit for bit with WGSL (`sand_common.wgsl`).
//!
//! A draw is a pure function of (seed, step, id, stream): no state to carry, no order
//! dependence, so the GPU's unordered threads and the CPU's loops see the same numbers.

/// Chris Wellons' `lowbias32` integer hash (2-round xorshift-multiply).
#[inline]
pub fn lowbias32(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// Hash of four words; the WGSL twin is `hash4`.
#[inline]
pub fn hash4(a: u32, b: u32, c: u32, d: u32) -> u32 {
    lowbias32(lowbias32(lowbias32(lowbias32(a) ^ b) ^ c) ^ d)
}

/// Uniform number in (0, 1] with 24 random bits: exact in f32 on both sides.
#[inline]
pub fn unit_open0(h: u32) -> f32 {
    ((h >> 8) + 1) as f32 * (1.0 / 16_777_216.0)
}

/// Uniform (0, 1] draw for (seed, step, id, stream).
#[inline]
pub fn uniform(seed: u32, step: u32, id: u32, stream: u32) -> f32 {
    unit_open0(hash4(seed, step, id, stream))
}

/// Folds a 64-bit scene seed into the 32-bit seed the kernels use.
pub fn fold_seed(seed: u64) -> u32 {
    lowbias32((seed as u32) ^ lowbias32((seed >> 32) as u32))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values_pin_the_wgsl_twin() {
        // These constants are repeated in the GPU test that checks the WGSL hash.
        assert_eq!(lowbias32(0), 0);
        // Values computed independently (Python, 32-bit wrapping arithmetic).
        assert_eq!(lowbias32(1), 0x6889_90c0);
        assert_eq!(hash4(1, 2, 3, 4), 0x934a_ddd8);
        assert_eq!(hash4(0xdead_beef, 7, 123_456, 3), 0xd38e_de67);
    }

    #[test]
    fn uniform_is_in_open_unit_interval_and_unbiased() {
        let mut sum = 0.0f64;
        let n = 200_000u32;
        for i in 0..n {
            let u = uniform(7, 3, i, 0);
            assert!(u > 0.0 && u <= 1.0);
            sum += u as f64;
        }
        let mean = sum / n as f64;
        assert!((mean - 0.5).abs() < 0.003, "mean {mean}");
    }
}
