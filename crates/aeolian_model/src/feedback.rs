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
    /// Aerodynamic launches allowed somewhere (a cell launches where the bed fluid shear,
    /// interpolated between tile centres, is above the fluid threshold).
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
            open |= uf[0] > k.fluid_threshold;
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

    /// The bed's fluid shear velocity at a point, bilinear between tile centres.
    #[inline]
    pub fn bed_shear_at(&self, fa: &FeedbackAt) -> f32 {
        if self.bed_shear.len() == 1 {
            return self.bed_shear[0];
        }
        let b = |j: usize| self.bed_shear[fa.tile[j] as usize];
        b(0) * fa.w[0] + b(1) * fa.w[1] + b(2) * fa.w[2] + b(3) * fa.w[3]
    }

    /// Whether a cell centred at (x, y) may launch aerodynamically (literature feedback gate).
    #[inline]
    pub fn launch_open_at(&self, k: &KernelParams, x: f32, y: f32) -> bool {
        self.bed_shear_at(&kernel::feedback_at(k, x, y)) > k.fluid_threshold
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
