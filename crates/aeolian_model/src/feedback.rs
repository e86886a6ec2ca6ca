//! Owen's wind feedback resolved in space: the field is cut into feedback tiles (at most
//! 16 × 16, `advanced.feedback_tile_m` on a side), each with its own grain-borne stress per
//! height bin and its own wind profile, so a sheltered patch that carries few grains keeps a
//! stronger near-bed wind than saturated open sand upwind, and a flux growing from an open
//! upwind edge is braked where it has grown, not by the field's mean. Grains read the wind
//! ratio bilinearly between tile centres (no steps at tile edges) and drop their drag into
//! the tile they fly in. f32 maths in the order of the WGSL `end_step` twin.

use crate::kernel::{self, FeedbackAt, KernelParams, FEEDBACK_BINS};
use crate::physics;
use crate::vegetation::WindField;

/// Largest number of feedback tiles along one axis.
pub const MAX_TILES_PER_AXIS: u32 = 16;
/// Largest number of feedback tiles (the GPU stats buffer has room for this many).
pub const MAX_TILES: usize = (MAX_TILES_PER_AXIS * MAX_TILES_PER_AXIS) as usize;

/// The feedback state of every tile (mean-field feedback: one tile).
#[derive(Clone, Debug, PartialEq)]
pub struct FeedbackState {
    /// Tiles along x and y.
    pub tiles: (u32, u32),
    /// Per tile, the smoothed grain-borne stress per height bin, Pa.
    pub tau_bins: Vec<[f32; FEEDBACK_BINS]>,
    /// Per tile, the wind-speed ratio U_fed/U_undisturbed at the bin edges (tile t's bins
    /// at t × FEEDBACK_BINS ..): what the grains fly in.
    pub wind_ratio: Vec<f32>,
    /// Per tile, the fluid shear velocity at the bed, m s⁻¹.
    pub bed_shear: Vec<f32>,
    /// Per tile, the mean of the baked wind-speed factor over its cells (1 without plants):
    /// a sheltered tile's air carries the stress ρa (f u*)², not ρa u*².
    pub tile_factor: Vec<f32>,
    /// Mean over tiles of the bed's fluid shear velocity, m s⁻¹ (u* when no grains fly).
    pub bed_shear_velocity_m_s: f32,
    /// Aerodynamic launches allowed somewhere (some tile's bed fluid shear is above the fluid
    /// threshold; each cell then launches at its [`Self::launch_share_at`] of the rate).
    pub open: bool,
}

impl FeedbackState {
    /// Undisturbed wind in every tile (ratio 1, bed shear u*, launches open).
    pub fn new(k: &KernelParams) -> Self {
        let n = (k.fb_tiles_x * k.fb_tiles_y) as usize;
        Self {
            tiles: (k.fb_tiles_x, k.fb_tiles_y),
            tau_bins: vec![[0.0; FEEDBACK_BINS]; n],
            wind_ratio: vec![1.0; n * FEEDBACK_BINS],
            bed_shear: vec![k.u_star; n],
            tile_factor: vec![1.0; n],
            bed_shear_velocity_m_s: k.u_star,
            open: true,
        }
    }

    /// Folds one step's drag sums (per tile and bin, `drag[t × FEEDBACK_BINS + i]`, in
    /// [`kernel::drag_units`] summed over grains) into each tile's averages and rewrites its
    /// wind ratios: τ_f(z) = ρa u*² − Σ_{bins at and above z} τ_i, integrated up from the bed
    /// with dU/dz = √(τ_f/ρa)/(κ z) (Anderson & Haff 1991; Kok & Renno 2009). In a tile
    /// whose mean wind factor is f, the air's stress is ρa (f u*)² and the ratio is taken
    /// against the sheltered profile f U(z) the grains fly in.
    pub fn step(&mut self, k: &KernelParams, drag: &[i64]) {
        let kappa = physics::KARMAN as f32;
        let ln_r = kernel::FEEDBACK_BIN_RATIO.ln();
        let (mut shear_sum, mut open) = (0.0f32, false);
        for (t, tau_t) in self.tau_bins.iter_mut().enumerate() {
            let us = self.tile_factor[t] * k.u_star;
            let tau = k.air_density * us * us;
            for (i, tb) in tau_t.iter_mut().enumerate() {
                // The GPU reads the sum as (hi, lo) words: f32(i32(hi)) × 2³² + f32(lo).
                let d = drag[t * FEEDBACK_BINS + i];
                let (hi, lo) = ((d >> 32) as i32, d as u32);
                let sum = hi as f32 * 4_294_967_296.0 + lo as f32;
                *tb += k.feedback_alpha * (sum * k.feedback_tau_scale - *tb);
            }
            let mut above = 0.0f32;
            let mut uf = [0.0f32; FEEDBACK_BINS];
            for i in (0..FEEDBACK_BINS).rev() {
                above += tau_t[i].max(0.0);
                uf[i] = ((tau - above).max(1.0e-6 * tau) / k.air_density).sqrt();
            }
            self.bed_shear[t] = uf[0];
            shear_sum += uf[0];
            // A cell launches where its own fed shear, f_c/f_t of the tile's, is above the
            // threshold ([`Self::cell_launch_share`]); cells' factors are at most
            // `max_cell_factor` (1, or 2 beside a trunk).
            open |= uf[0] * k.max_cell_factor > k.fluid_threshold * self.tile_factor[t];
            let ratio = &mut self.wind_ratio[t * FEEDBACK_BINS..(t + 1) * FEEDBACK_BINS];
            let mut z = kernel::FEEDBACK_Z_MIN_M;
            let mut u = if z > k.z0 { (uf[0] / kappa) * (z / k.z0).ln() } else { 0.0 };
            for (i, &ufi) in uf.iter().enumerate() {
                let base = if z > k.z0 { (us / kappa) * (z / k.z0).ln() } else { 0.0 };
                ratio[i] = if base > 0.0 { u / base } else { ufi / us.max(1.0e-12) };
                u += (ufi / kappa) * ln_r;
                z *= kernel::FEEDBACK_BIN_RATIO;
            }
        }
        self.bed_shear_velocity_m_s = shear_sum / self.tau_bins.len() as f32;
        self.open = open;
    }

    /// Tile `t`'s share of the undisturbed aerodynamic launch rate: the excess fluid stress
    /// at the bed over that of the tile's grain-free air, (u_b² − u_t²)/((f u*)² − u_t²) in
    /// [0, 1] (entrainment ∝ τ_f − τ_t: Anderson & Haff 1991; REFERENCE item 4). 0 where the
    /// bed shear is at or below the fluid threshold, 1 while no grains fly.
    #[inline]
    pub fn tile_launch_share(&self, k: &KernelParams, t: usize) -> f32 {
        let (ub, ut) = (self.bed_shear[t], k.fluid_threshold);
        if !(ub > ut) {
            return 0.0;
        }
        let us = self.tile_factor[t] * k.u_star;
        ((ub * ub - ut * ut) / (us * us - ut * ut)).min(1.0)
    }

    /// Tile `t`'s fed bed stress as a fraction of its grain-free air's, g² = u_b²/(f u*)² in
    /// [0, 1] (1 while no grains fly; 0 in a tile without air).
    #[inline]
    pub fn tile_fed_fraction(&self, k: &KernelParams, t: usize) -> f32 {
        let us = self.tile_factor[t] * k.u_star;
        if !(us > 0.0) {
            return 0.0;
        }
        let ub = self.bed_shear[t];
        ((ub * ub) / (us * us)).min(1.0)
    }

    /// The share of the undisturbed aerodynamic launch rate of a cell whose baked wind factor
    /// is `f_c` (vegetation): the cell's own excess bed stress over its grain-free air's,
    /// with the grain-borne part of the stress the tiles' (their fed fraction g², bilinear):
    /// (g² u² − u*t²)/(u² − u*t²) at u = f_c u*, in [0, 1] (Anderson & Haff 1991, as
    /// [`Self::tile_launch_share`], which it equals where f_c is the tile's mean factor). A
    /// wake cell's launches then fall continuously to 0 where its fed shear g u reaches the
    /// threshold, whatever the tile's mean shelter.
    #[inline]
    pub fn cell_launch_share(&self, k: &KernelParams, fa: &FeedbackAt, f_c: f32) -> f32 {
        let g2 = if self.bed_shear.len() == 1 {
            self.tile_fed_fraction(k, 0)
        } else {
            let g = |j: usize| self.tile_fed_fraction(k, fa.tile[j] as usize);
            g(0) * fa.w[0] + g(1) * fa.w[1] + g(2) * fa.w[2] + g(3) * fa.w[3]
        };
        let (u, ut) = (f_c * k.u_star, k.fluid_threshold);
        let ub2 = g2 * u * u;
        if !(ub2 > ut * ut) {
            return 0.0;
        }
        ((ub2 - ut * ut) / (u * u - ut * ut)).min(1.0)
    }

    /// The share of the undisturbed aerodynamic launch rate at a point: [`Self::tile_launch_share`]
    /// bilinear between tile centres, so it falls continuously to 0 where the bed shear
    /// reaches the threshold (an on/off gate drew its contour as a line in the bed).
    #[inline]
    pub fn launch_share_at(&self, k: &KernelParams, fa: &FeedbackAt) -> f32 {
        if self.bed_shear.len() == 1 {
            return self.tile_launch_share(k, 0);
        }
        let s = |j: usize| self.tile_launch_share(k, fa.tile[j] as usize);
        s(0) * fa.w[0] + s(1) * fa.w[1] + s(2) * fa.w[2] + s(3) * fa.w[3]
    }
}

/// The mean baked wind-speed factor of each feedback tile's cells (1 without plants), for
/// [`FeedbackState::tile_factor`] (the GPU gets the same numbers).
pub fn tile_wind_factors(k: &KernelParams, field: Option<&WindField>) -> Vec<f32> {
    let n = (k.fb_tiles_x * k.fb_tiles_y) as usize;
    let Some(f) = field.filter(|_| k.vegetation == 1) else {
        return vec![1.0; n];
    };
    let (mut sum, mut count) = (vec![0.0f64; n], vec![0u32; n]);
    for cy in 0..k.height {
        for cx in 0..k.width {
            let t = kernel::feedback_tile(k, (cx as f32 + 0.5) * k.cell_size, (cy as f32 + 0.5) * k.cell_size);
            sum[t] += f.cells[(cy * k.width + cx) as usize][0] as f64;
            count[t] += 1;
        }
    }
    sum.iter().zip(&count).map(|(&s, &c)| if c > 0 { (s / c as f64) as f32 } else { 1.0 }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::SandParams;

    /// The aerodynamic launch share is the excess bed stress (Anderson & Haff 1991): 1 in
    /// grain-free air, 0 at and below the fluid threshold, linear in u_b² between, and
    /// continuous in space across tiles on either side of the threshold (the on/off gate it
    /// replaced jumped from 1 to 0 at the contour where the interpolated shear crossed it).
    #[test]
    fn launch_share_is_the_excess_stress_and_continuous_in_space() {
        let mut p = SandParams { width: 100, height: 20, friction_velocity_m_s: 0.4, ..Default::default() };
        p.advanced.feedback_tile_m = 0.25; // 4 × 1 tiles
        let k = KernelParams::new(&p, 1.0);
        let mut fb = FeedbackState::new(&k);
        let ut = k.fluid_threshold;
        assert!(ut > 0.1 && ut < k.u_star);
        assert_eq!(fb.tile_launch_share(&k, 0), 1.0);
        // Tiles: grain-free, half the excess stress, at the threshold, far below it.
        let half = ((k.u_star * k.u_star + ut * ut) / 2.0).sqrt();
        fb.bed_shear = vec![k.u_star, half, ut, 0.5 * ut];
        let s: Vec<f32> = (0..4).map(|t| fb.tile_launch_share(&k, t)).collect();
        assert!((s[0] - 1.0).abs() < 1e-6 && (s[1] - 0.5).abs() < 1e-4 && s[2] == 0.0 && s[3] == 0.0, "{s:?}");
        // A sheltered tile (mean wind factor 0.8) is grain-free at bed shear 0.8 u*: share 1.
        fb.tile_factor[1] = 0.8;
        fb.bed_shear[1] = 0.8 * k.u_star;
        assert!((fb.tile_launch_share(&k, 1) - 1.0).abs() < 1e-5);
        // Along x, the share at cell centres never jumps by more than one cell's share of the
        // tile-to-tile change (bilinear: 1/25 of a step of at most 1, plus rounding).
        fb.bed_shear = vec![k.u_star, half, 0.9 * ut, k.u_star];
        let row: Vec<f32> = (0..100).map(|cx| fb.launch_share_at(&k, &kernel::feedback_at(&k, (cx as f32 + 0.5) * k.cell_size, 0.1))).collect();
        let jump = row.windows(2).map(|w| (w[1] - w[0]).abs()).fold(0.0f32, f32::max);
        assert!(jump <= 1.0 / 25.0 + 1e-4, "largest jump {jump}: {row:?}");
        assert!(row.iter().all(|&v| (0.0..=1.0).contains(&v)));
        assert!(row.iter().any(|&v| v < 0.05), "the sub-threshold tile's centre launches (almost) nothing");
    }

    /// A cell's share under its own wind factor: the tile's share where the cell's factor is
    /// the tile's mean, 1 in grain-free air above the threshold, and falling continuously to
    /// 0 across a wake (the factor falling cell by cell) where g u* f_c reaches the threshold
    /// — above the threshold of the cell's air, since the grains take their part.
    #[test]
    fn a_cells_share_is_its_own_excess_stress() {
        let p = SandParams { width: 40, height: 20, friction_velocity_m_s: 0.4, ..Default::default() };
        let k = KernelParams::new(&p, 1.0);
        let mut fb = FeedbackState::new(&k);
        let ut = k.fluid_threshold;
        let at = FeedbackAt::SINGLE;
        assert_eq!(fb.cell_launch_share(&k, &at, 1.0), 1.0);
        assert_eq!(fb.cell_launch_share(&k, &at, 0.9 * ut / k.u_star), 0.0, "below the threshold of the cell's air");
        assert_eq!(fb.cell_launch_share(&k, &at, 0.0), 0.0, "a trunk cell");
        // Grains fly: the tile's fed shear is 0.7 of its air's (mean factor 0.9).
        fb.tile_factor[0] = 0.9;
        fb.bed_shear[0] = 0.7 * 0.9 * k.u_star;
        assert!((fb.cell_launch_share(&k, &at, 0.9) - fb.tile_launch_share(&k, 0)).abs() < 1e-6);
        let shares: Vec<f32> = (0..=200).map(|i| fb.cell_launch_share(&k, &at, 1.0 - i as f32 * 0.005)).collect();
        let jump = shares.windows(2).map(|w| (w[1] - w[0]).abs()).fold(0.0f32, f32::max);
        assert!(jump < 0.05, "largest jump {jump} between factors 0.005 apart");
        assert!(shares.windows(2).all(|w| w[1] <= w[0] + 1e-6), "less shear, no more launches");
        // Zero from f_c = u*t / (0.7 u*) down, which is above the air's threshold u*t / u*.
        let f0 = ut / (0.7 * k.u_star);
        assert_eq!(fb.cell_launch_share(&k, &at, 0.99 * f0), 0.0);
        assert!(fb.cell_launch_share(&k, &at, 1.05 * f0) > 0.0);
    }
}
