//! CPU twins of the GPU passes (`crates/bevy_aeolian/src/shaders/sand.wgsl`): entrain,
//! advance (flight + landing + rebound/splash), deposit, collapse. Each function does what
//! the WGSL entry point of the same name does, in the same order, with the same f32 maths
//! and the same counter-based random numbers.

use crate::bed::SandBed;
use crate::bed_tiles::{BedTiles, MARCH_SHORTCUT};
use crate::feedback::FeedbackState;
use crate::kernel::{self, KernelParams, WindEnv, V3, COLLAPSE_DEN, COLLAPSE_W_AXIS, COLLAPSE_W_DIAG};
use crate::vegetation::WindField;
use crate::rng::{hash4, unit_open0};
use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;
use std::sync::atomic::Ordering;

/// Slot is free.
pub const FREE: u32 = 0;
/// Grain in flight.
pub const AIRBORNE: u32 = 1;
/// Grain at rest, waiting for the deposit pass to turn it into a quantum.
pub const RESTING: u32 = 2;
/// Grain that came in across an open edge this step ([`inflow_one`]): its height is still
/// counted from the bed under it, which [`advance_one`] adds when the grain first moves. The
/// bed there may belong to another entrainment group, which launches from it in the same
/// pass: read during entrain, it made GPU runs with inflow differ from run to run.
pub const ENTERING: u32 = 3;
/// Grain that came in across an open edge this step as a copy of a grain in flight
/// ([`inflow_source`]): it still holds that grain's position, so [`advance_one`] can read the
/// copied grain's height above its own bed (no bed is read during entrain, see [`ENTERING`])
/// and move it, at that height, to its entry point ([`inflow_point`] from its key).
pub const ENTERING_COPY: u32 = 5;

/// Random-stream tags (top bits of the 4th hash word).
pub const TAG_SKIP: u32 = 0x4000_0000;
pub const TAG_BIRTH: u32 = 0x8000_0000;
pub const TAG_INFLOW: u32 = 0x2000_0000;

/// One pool slot: 32 bytes, the layout of WGSL `Particle`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct Particle {
    pub pos: [f32; 3],
    pub flags: u32,
    pub vel: [f32; 3],
    /// Birth key: seeds every random draw of this grain, so slot order never matters.
    pub key: u32,
}

/// Event counters (64-bit; the GPU keeps them as lo/hi word pairs in this order).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    pub launches: u64,
    /// Landings that ended a hop (rest, rebound or splash); sliding contacts are not counted.
    pub impacts: u64,
    pub rebounds: u64,
    pub splashes: u64,
    pub deposits: u64,
    pub throttled: u64,
    pub particle_steps: u64,
    pub nonfinite: u64,
    /// Sum of downwind displacements of airborne grains, µm (positive and negative parts).
    pub flux_pos_um: u64,
    pub flux_neg_um: u64,
    /// Sum over cells and collapse iterations of |net collapse change|, quanta (each moved
    /// quantum counts twice: once leaving, once arriving).
    pub collapse_moved: u64,
    /// Collapse iterations that actually ran (not skipped as clean).
    pub collapse_iterations: u64,
    /// Grains that hit a trunk and bounced off it.
    pub plant_collisions: u64,
    /// Grains trapped inside a porous canopy.
    pub plant_traps: u64,
    /// Literature splash: ejecta asked for by impacts (launched next step by `entrain`).
    pub ejecta_requested: u64,
    /// Ejecta launched (a subset of `launches`).
    pub ejections: u64,
    /// Ejecta not launched: the cell had no sand left, the per-cell cap or a full pool.
    pub ejecta_dropped: u64,
    /// Open edges: grains that came in across the upwind edges (M quanta each).
    pub inflow: u64,
    /// Open edges: grains that flew out across an edge (M quanta each).
    pub outflow: u64,
}

/// Number of 64-bit counters.
pub const COUNTER_COUNT: usize = 19;
/// Where counter i sits in the GPU stats buffer, as a 64-bit index (words 2j, 2j + 1): the
/// first 17 lead the buffer, the open-edge pair came later and sits after the sculpt words.
pub const GPU_COUNTER_INDEX: [usize; COUNTER_COUNT] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 86, 87];

impl Counters {
    pub fn to_array(&self) -> [u64; COUNTER_COUNT] {
        [
            self.launches, self.impacts, self.rebounds, self.splashes, self.deposits, self.throttled,
            self.particle_steps, self.nonfinite, self.flux_pos_um, self.flux_neg_um, self.collapse_moved,
            self.collapse_iterations, self.plant_collisions, self.plant_traps, self.ejecta_requested,
            self.ejections, self.ejecta_dropped, self.inflow, self.outflow,
        ]
    }

    pub fn from_array(a: [u64; COUNTER_COUNT]) -> Self {
        Self {
            launches: a[0], impacts: a[1], rebounds: a[2], splashes: a[3], deposits: a[4], throttled: a[5],
            particle_steps: a[6], nonfinite: a[7], flux_pos_um: a[8], flux_neg_um: a[9], collapse_moved: a[10],
            collapse_iterations: a[11], plant_collisions: a[12], plant_traps: a[13], ejecta_requested: a[14],
            ejections: a[15], ejecta_dropped: a[16], inflow: a[17], outflow: a[18],
        }
    }

    /// Reads the GPU's lo/hi word pairs (the whole stats buffer, [`GPU_COUNTER_INDEX`]).
    pub fn from_gpu_words(words: &[u32]) -> Self {
        let mut a = [0u64; COUNTER_COUNT];
        for (v, &j) in a.iter_mut().zip(&GPU_COUNTER_INDEX) {
            *v = words[2 * j] as u64 | ((words[2 * j + 1] as u64) << 32);
        }
        Self::from_array(a)
    }

    /// Grains in the air: every launch or incoming grain ends in exactly one deposit or
    /// one exit across an open edge.
    pub fn airborne(&self) -> u64 {
        (self.launches + self.inflow).saturating_sub(self.deposits + self.outflow)
    }

    /// Ejecta asked for by impacts and not yet launched or dropped: the next step's `entrain`
    /// launches them (each impact's request is settled there, all at once).
    pub fn ejecta_pending(&self) -> u64 {
        self.ejecta_requested.saturating_sub(self.ejections + self.ejecta_dropped)
    }

    pub fn add(&mut self, o: &Counters) {
        let (a, b) = (self.to_array(), o.to_array());
        let mut s = [0u64; COUNTER_COUNT];
        for i in 0..COUNTER_COUNT {
            s[i] = a[i] + b[i];
        }
        *self = Self::from_array(s);
    }
}

/// Cell index of a horizontal position (clamped into the grid).
#[inline]
pub fn cell_of(k: &KernelParams, p: V3) -> usize {
    // Clamped as floats before the cast, exactly as the WGSL twin does.
    let cx = kernel::floor(p[0] * k.inv_cell_size).clamp(0.0, (k.width - 1) as f32) as u32;
    let cy = kernel::floor(p[1] * k.inv_cell_size).clamp(0.0, (k.height - 1) as f32) as u32;
    (cy * k.width + cx) as usize
}

#[inline]
fn surface_m(k: &KernelParams, bed: &SandBed, i: usize) -> f32 {
    bed.surface_q(i) as f32 * k.quantum_m
}

/// The air over cell `i`: bed height, and the baked wind factor and z0 if plants exist.
#[inline]
pub fn env_of(k: &KernelParams, bed: &SandBed, veg: Option<&WindField>, i: usize) -> WindEnv {
    match veg {
        Some(f) if k.vegetation == 1 => WindEnv::local(surface_m(k, bed, i), f.cells[i][0], f.cells[i][1]),
        _ => WindEnv::bare(k, surface_m(k, bed, i)),
    }
}

/// Minimal-image offset on a periodic axis (WGSL twin: same floor form).
#[inline]
pub fn min_image(d: f32, len: f32) -> f32 {
    d - kernel::floor(d / len + 0.5) * len
}

#[inline]
fn is_trunk(veg: Option<&WindField>, i: usize) -> bool {
    veg.is_some_and(|f| f.is_trunk(i))
}

/// A coordinate after a move: wrapped into [0, len) on a periodic field, unchanged with
/// open edges (a grain past an edge leaves; see [`outside`]).
#[inline]
pub fn fold(k: &KernelParams, x: f32, len: f32) -> f32 {
    if k.open_edges == 1 { x } else { wrap(x, len) }
}

/// Offset between two points on one axis: the periodic minimal image, or the plain
/// difference with open edges.
#[inline]
pub fn offset(k: &KernelParams, d: f32, len: f32) -> f32 {
    if k.open_edges == 1 { d } else { min_image(d, len) }
}

/// Whether a horizontal position lies outside the field (open edges: the grain is gone).
#[inline]
pub fn outside(k: &KernelParams, p: V3) -> bool {
    !(p[0] >= 0.0 && p[0] < k.domain_x && p[1] >= 0.0 && p[1] < k.domain_y)
}

/// Neighbour index along one axis: periodic wrap, or clamped to the edge cell with open edges
/// (the bed beyond an open edge reads as the edge cell's: zero gradient).
#[inline(always)]
pub fn edge_index(k: &KernelParams, i: i32, n: i32) -> i32 {
    if k.open_edges == 1 { i.clamp(0, n - 1) } else { wrap_index(i, n) }
}

/// Periodic wrap of a coordinate into [0, len).
#[inline]
pub fn wrap(x: f32, len: f32) -> f32 {
    let w = x - kernel::floor(x / len) * len;
    if w >= len || w < 0.0 {
        0.0
    } else {
        w
    }
}

/// Bed surface at a horizontal point, bilinear between cell centres (periodic), m. Landings
/// test against this continuous surface, not the cell staircase: a staircase lets a raised
/// cell catch the grains that graze it, which grows a two-cell numerical mode.
#[inline]
pub fn surface_bilinear(k: &KernelParams, bed: &SandBed, x: f32, y: f32) -> f32 {
    surface_grad(k, bed, x, y).0
}

/// The bilinear surface and its gradient (∂z/∂x, ∂z/∂y) at a horizontal point: the slope
/// the grain actually lands on (impact normal, downslope roll), from the same four cells.
#[inline]
pub fn surface_grad(k: &KernelParams, bed: &SandBed, x: f32, y: f32) -> (f32, f32, f32) {
    bilinear_grad(k, x, y, |i| surface_m(k, bed, i))
}

/// A per-cell value `at(cell)` between cell centres at a horizontal point, and its gradient,
/// by the bed's edge rule (periodic wrap, or clamped at open edges): the interpolation of
/// [`surface_grad`], for any cell quantity.
#[inline(always)]
pub fn bilinear_grad(k: &KernelParams, x: f32, y: f32, mut at: impl FnMut(usize) -> f32) -> (f32, f32, f32) {
    let fx = x * k.inv_cell_size - 0.5;
    let fy = y * k.inv_cell_size - 0.5;
    let (ix, iy) = (kernel::floor(fx), kernel::floor(fy));
    let (tx, ty) = (fx - ix, fy - iy);
    let (w, h) = (k.width as i32, k.height as i32);
    let (ix, iy) = (ix as i32, iy as i32);
    let x0 = edge_index(k, ix, w);
    let y0 = edge_index(k, iy, h);
    let x1 = edge_index(k, ix + 1, w);
    let y1 = edge_index(k, iy + 1, h);
    let (r0, r1) = ((y0 * w) as usize, (y1 * w) as usize);
    let (z00, z10) = (at(r0 + x0 as usize), at(r0 + x1 as usize));
    let (z01, z11) = (at(r1 + x0 as usize), at(r1 + x1 as usize));
    let a = z00 + tx * (z10 - z00);
    let b = z01 + tx * (z11 - z01);
    let gx = ((z10 - z00) + ty * ((z11 - z01) - (z10 - z00))) * k.inv_cell_size;
    let gy = (b - a) * k.inv_cell_size;
    (a + ty * (b - a), gx, gy)
}

/// Upward unit normal of a surface with gradient (gx, gy).
#[inline]
pub fn normal_of(gx: f32, gy: f32) -> V3 {
    let v = [-gx, -gy, 1.0];
    kernel::scale(v, 1.0 / kernel::length(v))
}

/// Bound on the bed's slope used to skip marching a step that stays well above the bed:
/// steeper than any sand's repose angle (tan 56°), with room for slopes that deposits build
/// between collapse passes.
pub const MARCH_SLOPE_BOUND: f32 = 1.5;
/// At most this many bed tests along one step.
pub const MARCH_MAX_SAMPLES: u32 = 64;

/// Where along the straight step p0 → p1 the grain first meets the bed, as a fraction of the
/// step (None: it stays above). A step longer than a cell is tested at every cell length, so
/// a grain cannot fly through a crest thinner than its step; the crossing is interpolated
/// between the last sample above and the first at or below the bed. A grain that starts
/// below the surface (just launched from a cell-centre height) lands only if it is still
/// below at the end. `zb1` is the bed at p1, `zc0` the cell-centre height under p0.
#[inline]
pub fn landing_fraction(k: &KernelParams, bed: &SandBed, tiles: &BedTiles, p0: V3, p1: V3, zb1: f32, zc0: f32) -> Option<f32> {
    let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
    let l = (dx * dx + dy * dy).sqrt();
    let cells = l * k.inv_cell_size;
    let h1 = p1[2] - zb1;
    let clear = p0[2].min(p1[2]) - zc0.max(zb1) > MARCH_SLOPE_BOUND * (0.5 * l + k.cell_size);
    if !(cells > 1.0) || clear {
        if h1 > 0.0 {
            return None;
        }
        let h0 = p0[2] - zb1;
        return Some(if h0 > 0.0 { h0 / (h0 - h1) } else { 1.0 });
    }
    if tiles.path_above(k, p0, p1) {
        return None;
    }
    let n = (cells.min(MARCH_MAX_SAMPLES as f32) as u32 + 1).min(MARCH_MAX_SAMPLES);
    let inv_n = 1.0 / n as f32;
    let mut h_prev = p0[2] - surface_bilinear(k, bed, p0[0], p0[1]);
    let mut t_prev = 0.0f32;
    for i in 1..=n {
        let t = i as f32 * inv_n;
        let h = if i == n { h1 } else { p0[2] + t * (p1[2] - p0[2]) - surface_bilinear(k, bed, p0[0] + t * dx, p0[1] + t * dy) };
        if h <= 0.0 {
            if h_prev > 0.0 {
                return Some(t_prev + (t - t_prev) * (h_prev / (h_prev - h)));
            }
            if i == n {
                return Some(1.0);
            }
        }
        h_prev = h;
        t_prev = t;
    }
    None
}

/// Gravity below the angle of repose: a grain coming to rest at `p` on a slope (gx, gy)
/// rolls downslope by `roll_length` × |slope| / tan(repose), at most `roll_length`. The cell
/// it ends in takes the quantum, so the mean downslope transport per resting grain is that
/// distance exactly (the cell crossing is the stochastic rounding).
#[inline]
pub fn roll_downslope(k: &KernelParams, p: &mut V3, gx: f32, gy: f32) {
    let s2 = gx * gx + gy * gy;
    if k.roll_length > 0.0 && s2 > 0.0 {
        let s = s2.sqrt();
        let r = k.roll_length * (s * k.inv_tan_repose).min(1.0) / s;
        // With open edges a grain that rolls past an edge rests in the edge cell (cell_of clamps).
        p[0] = fold(k, p[0] - gx * r, k.domain_x);
        p[1] = fold(k, p[1] - gy * r, k.domain_y);
    }
}

/// Widest window of [`smoothed_slope`], cells either side of the point.
pub const SLOPE_WINDOW_MAX_CELLS: usize = 12;
/// Least weighted variance of cell offsets (cells², per unit weight) that counts as spread
/// in [`smoothed_slope`]: a window of two or more cells has ≥ 0.2, one cell only rounding.
pub const SLOPE_MIN_SPREAD: f32 = 1.0e-3;

/// The bed orientation an impact meets at (x, y): [`smoothed_slope`] when the scene's width
/// spans a cell or more, else the bilinear gradient (gx, gy) of the cells under it.
#[inline]
pub fn bed_slope(k: &KernelParams, bed: &SandBed, x: f32, y: f32, gx: f32, gy: f32) -> (f32, f32) {
    if k.slope_width_cells >= 1.0 { smoothed_slope(k, bed, x, y) } else { (gx, gy) }
}

/// The bed's slope at (x, y) on the scale `slope_width_cells` (Gaussian σ): the gradient of
/// the plane fitted by weighted least squares to the cell heights in the 2r × 2r cells
/// around the point, r = ⌊2σ⌋ + 1 (at most [`SLOPE_WINDOW_MAX_CELLS`]). Exact on a plane, so
/// a uniform slope deflects grains as the bilinear surface does; relief shorter than ~σ (a
/// parcel's shot noise) averages out. Cells past an open edge are left out, not
/// clamped. Heights are taken relative to the cell under the point, in quanta, so the sums
/// keep their precision; the weights are separable (2 × 2r exponentials per call).
pub fn smoothed_slope(k: &KernelParams, bed: &SandBed, x: f32, y: f32) -> (f32, f32) {
    let s = k.slope_width_cells;
    let r = ((2.0 * s) as usize + 1).min(SLOPE_WINDOW_MAX_CELLS);
    let inv_2s2 = 0.5 / (s * s);
    let fx = x * k.inv_cell_size - 0.5;
    let fy = y * k.inv_cell_size - 0.5;
    let (cx, cy) = (kernel::floor(fx), kernel::floor(fy));
    let (tx, ty) = (fx - cx, fy - cy);
    let (w, h) = (k.width as i32, k.height as i32);
    let (ix0, iy0) = (cx as i32 + 1 - r as i32, cy as i32 + 1 - r as i32);
    let mut wx = [0.0f32; 2 * SLOPE_WINDOW_MAX_CELLS];
    let mut wy = [0.0f32; 2 * SLOPE_WINDOW_MAX_CELLS];
    for i in 0..2 * r {
        let o = i as f32 - (r - 1) as f32;
        wx[i] = (-(o - tx) * (o - tx) * inv_2s2).exp();
        wy[i] = (-(o - ty) * (o - ty) * inv_2s2).exp();
    }
    let base = bed.surface_q((edge_index(k, cy as i32, h) * w + edge_index(k, cx as i32, w)) as usize);
    let (mut sw, mut sx, mut sy, mut sxx, mut sxy, mut syy, mut sh, mut sxh, mut syh) = (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for j in 0..2 * r {
        let iy = iy0 + j as i32;
        if k.open_edges == 1 && (iy < 0 || iy >= h) {
            continue;
        }
        let row = (wrap_index(iy, h) * w) as usize;
        let dy = j as f32 - (r - 1) as f32 - ty;
        for i in 0..2 * r {
            let ix = ix0 + i as i32;
            if k.open_edges == 1 && (ix < 0 || ix >= w) {
                continue;
            }
            let dx = i as f32 - (r - 1) as f32 - tx;
            let wt = wy[j] * wx[i];
            let z = (bed.surface_q(row + wrap_index(ix, w) as usize) - base) as f32;
            sw += wt;
            sx += wt * dx;
            sy += wt * dy;
            sxx += wt * dx * dx;
            sxy += wt * dx * dy;
            syy += wt * dy * dy;
            sh += wt * z;
            sxh += wt * dx * z;
            syh += wt * dy * z;
        }
    }
    // z = a + b dx + c dy: the normal equations after removing the weighted means.
    let (mx, my, mh) = (sx / sw, sy / sw, sh / sw);
    let cxx = sxx - sx * mx;
    let cxy = sxy - sx * my;
    let cyy = syy - sy * my;
    let cxh = sxh - sx * mh;
    let cyh = syh - sy * mh;
    let det = cxx * cyy - cxy * cxy;
    let unit = k.quantum_m * k.inv_cell_size;
    // A window one cell wide in x or y (an open 1 × N field) has no spread that way (only
    // rounding): no slope along it, and the other axis alone.
    let eps = SLOPE_MIN_SPREAD * sw;
    if !(cxx > eps && cyy > eps && det > eps * eps) {
        return (if cxx > eps { cxh / cxx * unit } else { 0.0 }, if cyy > eps { cyh / cyy * unit } else { 0.0 });
    }
    let scale = unit / det;
    ((cyy * cxh - cxy * cyh) * scale, (cxx * cyh - cxy * cxh) * scale)
}

/// `i` wrapped into [0, n): two compares for the [−n, 2n) that wrapped grains produce (the
/// WGSL twin has only these), a remainder otherwise.
#[inline(always)]
pub fn wrap_index(i: i32, n: i32) -> i32 {
    if i < 0 {
        if i >= -n { i + n } else { i.rem_euclid(n) }
    } else if i >= n {
        if i < 2 * n { i - n } else { i.rem_euclid(n) }
    } else {
        i
    }
}

/// Launch velocity from four uniform draws.
#[inline]
pub fn launch_velocity(k: &KernelParams, speed: f32, r_angle: f32, r_azimuth: f32) -> V3 {
    let alpha = k.angle_min + r_angle * k.angle_span;
    let delta = (2.0 * r_azimuth - 1.0) * k.lateral_spread;
    directed_velocity(k, speed, alpha, delta)
}

/// `speed` at elevation `alpha`, turned by `delta` from the wind direction.
#[inline]
fn directed_velocity(k: &KernelParams, speed: f32, alpha: f32, delta: f32) -> V3 {
    let (sd, cd) = delta.sin_cos();
    let hx = k.wind_dir_x * cd - k.wind_dir_y * sd;
    let hy = k.wind_dir_x * sd + k.wind_dir_y * cd;
    let (sa, ca) = alpha.sin_cos();
    [speed * ca * hx, speed * ca * hy, speed * sa]
}

/// Uniform draw number `r` of the grain with birth key `key` at `step`.
#[inline]
pub fn grain_draw(key: u32, step: u32, r: u32) -> f32 {
    unit_open0(hash4(key, step, r, 0x68e3_1da4))
}

/// What an impact does to a grain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Impact {
    Rest,
    /// Too slow to leave the bed: the grain keeps only its damped tangential velocity.
    Slide(V3),
    Rebound(V3),
    Splash(V3),
}

/// What an impact does: the grain's fate, and how many bed grains it ejects (literature
/// splash only; the entrain pass launches them next step from the impact cell).
pub fn impact_response(k: &KernelParams, v: V3, n: V3, key: u32, step: u32, sand_available: bool) -> (Impact, u32) {
    if k.splash_model == 1 {
        literature_impact(k, v, n, key, step, sand_available)
    } else {
        (paper_impact(k, v, n, key, step, sand_available), 0)
    }
}

/// Paper 2.1.3: split the velocity against the bed normal, damp both parts, snap small ones
/// to zero. A grain whose normal part is snapped slides (or rests when nothing is left); an
/// energetic one rebounds, or (if the cell has sand) splashes one bed grain that leaves with
/// the rebound speed at a launch angle while the incident grain stops.
pub fn paper_impact(k: &KernelParams, v: V3, n: V3, key: u32, step: u32, sand_available: bool) -> Impact {
    let vn = kernel::dot(v, n);
    let vt = kernel::sub(v, kernel::scale(n, vn));
    let mut vn1 = -vn * k.normal_restitution;
    let mut vt1 = kernel::scale(vt, k.tangential_restitution);
    if vn1 < k.rest_speed {
        vn1 = 0.0;
    }
    if kernel::length(vt1) < k.rest_speed {
        vt1 = [0.0; 3];
    }
    if vn1 == 0.0 {
        // Cannot leave the bed: slide on with the damped tangential velocity (creep), or rest.
        return if vt1 == [0.0; 3] { Impact::Rest } else { Impact::Slide(vt1) };
    }
    let vr = kernel::add(vt1, kernel::scale(n, vn1));
    let p_reb = k.rebound_max * (1.0 - (-k.rebound_rate * kernel::length(v)).exp());
    if grain_draw(key, step, 1) <= p_reb || !sand_available {
        return Impact::Rebound(vr);
    }
    let s = kernel::length(vr);
    let hl = (vt1[0] * vt1[0] + vt1[1] * vt1[1]).sqrt();
    let (hx, hy) = if hl > 0.0 { (vt1[0] / hl, vt1[1] / hl) } else { (k.wind_dir_x, k.wind_dir_y) };
    let alpha = k.angle_min + grain_draw(key, step, 2) * k.angle_span;
    let (sa, ca) = alpha.sin_cos();
    Impact::Splash([s * ca * hx, s * ca * hy, s * sa])
}

/// Rebound restitution of sand on a sand bed: e = v_out/v_in = E0 − E1 sin θ. Least-squares
/// fit (rms 0.048) to 28 measured impact series of sand on sand, θ = 8–47°: Willetts & Rice
/// (1989, three sizes), Rice et al. (1995, three sizes), Zhou et al. (2006), Gordon & McKenna
/// Neuman (2009) and Chen et al. (2018), as tabulated in docs/validation.md ("Splash"). The
/// form is Beladjine et al.'s (2007); their coefficients (0.87, 0.72), measured with 6 mm
/// beads, are 0.13 too elastic for sand (rms 0.139 on the same data).
pub const REBOUND_E: [f32; 2] = [0.76, 0.78];
/// Vertical restitution e_z = v_z,out/|v_z,in| = EZ0 / sin θ − EZ1, fitted to the same data
/// (rms 0.30; the measured e_z at 8–15° spread over 0.9–3.3): shallow impacts leave steeper
/// than they came (e_z > 1 below ~15°, REFERENCE item 4).
pub const REBOUND_EZ: [f32; 2] = [0.40, 0.39];

/// The fitted rebound restitution e(θ) = v_out/v_in at sin θ ([`REBOUND_E`]), in [0, 1].
#[inline]
pub fn rebound_restitution(sin_t: f32) -> f32 {
    (REBOUND_E[0] - REBOUND_E[1] * sin_t).clamp(0.0, 1.0)
}

/// Share of its kinetic energy an impactor at sin θ leaves in the bed when it rebounds with
/// the fitted restitution: 1 − e(θ)² ([`rebound_restitution`]).
#[inline]
pub fn impact_energy_loss(sin_t: f32) -> f32 {
    let e = rebound_restitution(sin_t);
    1.0 - e * e
}

/// Literature splash (REFERENCE item 4). Rebound with probability max(1 − e^{−rate v});
/// speed e v with e from [`REBOUND_E`] and vertical part e_z |v_n| from [`REBOUND_EZ`],
/// capped at 85° elevation; otherwise the grain rests. Ejecta: N = ⌊n̄⌋ plus one with the
/// fractional probability, n̄ = a v/√(gd) × the energy-loss ratio of the bed's tilt
/// ([`impact_energy_loss`]), cut so that N × ⟨v_ej²⟩ never exceeds the kinetic
/// energy the impactor lost (so no impact creates energy).
pub fn literature_impact(k: &KernelParams, v: V3, n: V3, key: u32, step: u32, sand_available: bool) -> (Impact, u32) {
    let s = kernel::length(v);
    let vn = kernel::dot(v, n);
    let sin_t = (-vn / s.max(1e-12)).clamp(1e-3, 1.0);
    let vt = kernel::sub(v, kernel::scale(n, vn));
    let p_reb = k.rebound_max * (1.0 - (-k.rebound_rate * s).exp());
    let mut out_sq = 0.0f32;
    let mut fate = Impact::Rest;
    if grain_draw(key, step, 1) <= p_reb {
        let vout = rebound_restitution(sin_t) * s;
        if vout >= k.rest_speed {
            let ez = REBOUND_EZ[0] / sin_t - REBOUND_EZ[1];
            let vz = (ez * -vn).clamp(0.0, vout * 0.996_194_7); // sin 85°
            let vh = (vout * vout - vz * vz).max(0.0).sqrt();
            let tl = kernel::length(vt);
            let th = if tl > 1e-9 { kernel::scale(vt, 1.0 / tl) } else { [k.wind_dir_x, k.wind_dir_y, 0.0] };
            // Out-of-plane spread: turn the rebound direction about the bed normal.
            let (sd, cd) = ((2.0 * grain_draw(key, step, 5) - 1.0) * k.rebound_lateral_spread).sin_cos();
            let th = kernel::add(kernel::scale(th, cd), kernel::scale(kernel::cross(n, th), sd));
            fate = Impact::Rebound(kernel::add(kernel::scale(th, vh), kernel::scale(n, vz)));
            out_sq = vout * vout;
        }
    }
    if !sand_available {
        return (fate, 0);
    }
    // The ejecta share the energy the impactor leaves in the bed (the energy splitting of
    // Ho et al. 2012, as used by Lämmel et al. 2017): the mean number a v/√(gd) is measured
    // on flat beds, so it is scaled by that loss at the angle to the local bed over the loss
    // at the angle to the horizontal — 1 on a flat bed, more on a face turned towards the
    // impacts (the stoss), less on one turned away. This slope dependence is what moves the
    // crests downwind (docs/validation.md, "The ripples grow in place").
    let sin_h = (-v[2] / s.max(1e-12)).clamp(1e-3, 1.0);
    let nbar = k.ejecta_per_speed * s * impact_energy_loss(sin_t) / impact_energy_loss(sin_h).max(1e-3);
    let mut ne = nbar.floor();
    if grain_draw(key, step, 4) <= nbar - ne {
        ne += 1.0;
    }
    let budget = ((s * s - out_sq) / k.ejecta_energy).floor().max(0.0);
    (fate, ne.min(budget).min(64.0) as u32)
}

/// Velocity of an ejected grain from three uniform draws: exponential speed (cut at the
/// maximum), elevation uniform in the ejecta range, azimuth spread about the wind.
#[inline]
pub fn ejecta_velocity(k: &KernelParams, r_speed: f32, r_angle: f32, r_azimuth: f32) -> V3 {
    let speed = (-k.ejecta_speed_mean * r_speed.ln()).min(k.ejecta_speed_max);
    let alpha = k.ejecta_angle_min + r_angle * k.ejecta_angle_span;
    let delta = (2.0 * r_azimuth - 1.0) * k.ejecta_lateral_spread;
    directed_velocity(k, speed, alpha, delta)
}

/// Sub-cell units of the impact point carried with ejecta requests (1/1024 of a cell).
pub const IMPACT_POINT_UNITS: f32 = 1024.0;

/// Entrainment: group `g` owns cells g, g+G, … and pool slots g, g+G, …, so launches and slot
/// allocation need no atomics and are deterministic (and could run in parallel: they touch
/// disjoint cells and slots). Each group first launches the ejecta its cells were asked for
/// in the last step (`pending`, literature splash; emptied here), then the aerodynamic
/// launches. `pending` holds three cell-count blocks: ejecta asked for, and the ejecta-
/// weighted sums of the impact points' x and y within the cell (in 1/1024 cell), so ejecta
/// leave from where the grains hit, not from anywhere in the cell. `cells_can_launch` is
/// `veg`'s [`WindField::can_launch`] (ignored without plants), which the caller keeps from
/// the bake: it changes only with the plants, and scanning the cells every step cost a third
/// of an idle step under Demo 4's cover. Returns true if any grain launched.
#[allow(clippy::too_many_arguments)]
pub fn entrain(k: &KernelParams, step: u32, bed: &mut SandBed, parts: &mut [Particle], pending: &mut [u32], veg: Option<&WindField>, cells_can_launch: bool, fb: &FeedbackState, c: &mut Counters) -> bool {
    let veg = veg.filter(|_| k.vegetation == 1);
    let wind = aerodynamic_attempts_matter(k, veg.is_none() || cells_can_launch);
    let eject = k.splash_model == 1 && pending[..k.cell_count as usize].iter().any(|&n| n > 0);
    let inflow = inflow_count(k, step);
    if !wind && !eject && inflow == 0 {
        return false;
    }
    let mut view = GroupView { bed, parts, pending, veg, fb };
    let mut any = false;
    // The incoming grains first, every group's (the WGSL `inflow` dispatch before `entrain`):
    // they copy grains in flight from any group's slots ([`inflow_source`]), which only the
    // last step has written until this step's launches begin.
    if inflow > 0 {
        // The grains in flight at the step's start (the GPU's list count, LIST_IN_FLIGHT).
        let n = view.parts.iter().filter(|q| q.flags == AIRBORNE).count() as u32;
        let window = inflow_window(k, n);
        for g in 0..k.group_count {
            any |= inflow_group(k, step, g, &mut view, inflow, window, c);
        }
    }
    // Sequential: measured faster than a rayon split (96 vs 164 µs per Demo-1 step), since a
    // group's work is one or two hashes.
    for g in 0..k.group_count {
        any |= entrain_group(k, step, g, &mut view, eject, wind, c);
    }
    any
}

/// Whether this step's aerodynamic launch attempts can change anything: the wind launches
/// (`launch_prob` > 0, feedback gate open) fast enough to fly, and some cell can launch
/// (`cells_can_launch`: [`WindField::can_launch`] under plants, true without). Where plants
/// leave no cell a launch ratio every attempt is refused before it touches a slot or a
/// counter, and a group's attempts come after its ejecta and inflow, so skipping them is
/// exact — except `launch_prob` ≥ 1 (the hard-input mode of whole launches per cell), which
/// counts launches over the per-cell cap as throttled before any ratio is read. The GPU
/// engine skips entrain on the same rule (`GpuSandEngine::saltation_needed`).
#[inline]
pub fn aerodynamic_attempts_matter(k: &KernelParams, cells_can_launch: bool) -> bool {
    k.launch_prob > 0.0 && k.launch_speed >= k.rest_speed && (cells_can_launch || k.launch_prob >= 1.0)
}

/// The group that takes incoming grain 0 this step (see [`entrain_group`]).
#[inline]
pub fn inflow_offset(k: &KernelParams, step: u32) -> u32 {
    hash4(k.seed, step, 0x1AF1_0E58, TAG_INFLOW) % k.group_count
}

/// Grains coming in across the upwind edges this step (open edges): `inflow_per_step` with
/// stochastic rounding of its fraction (one draw per step, the same on both backends).
#[inline]
pub fn inflow_count(k: &KernelParams, step: u32) -> u32 {
    if !(k.inflow_per_step > 0.0) {
        return 0;
    }
    let n = kernel::floor(k.inflow_per_step);
    let u = unit_open0(hash4(k.seed, step, 0x1AF1_0E57, TAG_INFLOW));
    (n as u32).saturating_add(u32::from(u <= k.inflow_per_step - n))
}

/// What [`entrain`]'s groups work on.
struct GroupView<'a> {
    bed: &'a mut SandBed,
    parts: &'a mut [Particle],
    pending: &'a mut [u32],
    veg: Option<&'a WindField>,
    fb: &'a FeedbackState,
}

/// With wind feedback, the share of the undisturbed aerodynamic launch rate at `cell`'s
/// centre ([`FeedbackState::launch_share_at`]: the excess bed stress, bilinear between tile
/// centres; with plants [`FeedbackState::cell_launch_share`], the cell's own excess stress
/// under its baked wind factor); 1 without feedback.
#[inline]
fn launch_share(k: &KernelParams, fb: &FeedbackState, veg: Option<&WindField>, cell: usize) -> f32 {
    if k.feedback != 1 {
        return 1.0;
    }
    let (cx, cy) = ((cell as u32 % k.width) as f32, (cell as u32 / k.width) as f32);
    let fa = kernel::feedback_at(k, (cx + 0.5) * k.cell_size, (cy + 0.5) * k.cell_size);
    match veg {
        Some(f) => fb.cell_launch_share(k, &fa, f.cells[cell][0]),
        None => fb.launch_share_at(k, &fa),
    }
}

/// Why a launch did or did not happen.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Launch {
    Done,
    /// The pool slots of the group are full (counted as throttled).
    NoSlot,
    /// No sand in the cell, vegetation thinning, or a too-slow local wind.
    None,
}

/// The body of the WGSL `inflow` entry point for one group: its share of the incoming grains
/// (j = g, g + G, … < `inflow`, shifted by the step's offset), into its free slots.
fn inflow_group(k: &KernelParams, step: u32, g: u32, view: &mut GroupView, inflow: u32, window: u32, c: &mut Counters) -> bool {
    let gc = k.group_count;
    let nslots = if k.capacity > g { (k.capacity - g).div_ceil(gc) } else { 0 };
    let mut st = GroupState { slot: 0, attempts: 0 };
    let mut any = false;
    // Incoming grain j goes to group (j + offset) mod G, the offset drawn per step: every group
    // takes its share of the inflow in turn (grain j to group j alone would keep groups 0 … N−1
    // — the cells of every 16th row near the edge on a 256-wide grid — short of free slots, and
    // their cells would launch less: measured as lines in the bed).
    let mut j = (g + gc - inflow_offset(k, step)) % gc;
    while j < inflow {
        match inflow_one(k, step, g, nslots, window, &mut st, view) {
            Launch::Done => {
                c.inflow += 1;
                any = true;
            }
            _ => c.throttled += 1,
        }
        j += gc;
    }
    any
}

/// The body of the WGSL `entrain` entry point for one group: its cells' ejecta, then
/// aerodynamic launches.
fn entrain_group(k: &KernelParams, step: u32, g: u32, view: &mut GroupView, eject: bool, wind: bool, c: &mut Counters) -> bool {
    let gc = k.group_count;
    let ncells = (k.cell_count - g).div_ceil(gc);
    let nslots = if k.capacity > g { (k.capacity - g).div_ceil(gc) } else { 0 };
    let mut st = GroupState { slot: 0, attempts: 0 };
    let mut any = false;
    if eject {
        for i in 0..ncells {
            let cell = (g + i * gc) as usize;
            let want = view.pending[cell];
            if want == 0 {
                continue;
            }
            let nc = k.cell_count as usize;
            let at = (view.pending[nc + cell] / want, view.pending[2 * nc + cell] / want);
            view.pending[cell] = 0;
            view.pending[nc + cell] = 0;
            view.pending[2 * nc + cell] = 0;
            let n = want.min(k.max_launches_per_cell);
            let mut done = 0u32;
            for _ in 0..n {
                match launch_one(k, step, g, cell, nslots, &mut st, view, Some(at), 1.0) {
                    Launch::Done => done += 1,
                    _ => break, // no sand or no slot: the rest cannot launch either
                }
            }
            c.ejections += done as u64;
            c.launches += done as u64;
            c.ejecta_dropped += (want - done) as u64;
            any |= done > 0;
        }
    }
    if !wind {
        return any;
    }
    let n_full = k.launch_prob.floor() as u32;
    let frac = k.launch_prob - n_full as f32;
    let count = |r: Launch, c: &mut Counters| match r {
        Launch::Done => {
            c.launches += 1;
            true
        }
        Launch::NoSlot => {
            c.throttled += 1;
            false
        }
        _ => false,
    };
    if n_full > 0 {
        for i in 0..ncells {
            let cell = (g + i * gc) as usize;
            let n = n_full.min(k.max_launches_per_cell);
            c.throttled += (n_full - n) as u64;
            let share = launch_share(k, view.fb, view.veg, cell);
            if !(share > 0.0) {
                continue;
            }
            for _ in 0..n {
                let r = launch_one(k, step, g, cell, nslots, &mut st, view, None, share);
                any |= count(r, c);
            }
        }
    }
    if frac > 0.0 && k.skip_log < 0.0 {
        let mut i: f32 = -1.0;
        let mut e = 0u32;
        loop {
            let u = unit_open0(hash4(k.seed, step, g, TAG_SKIP | e));
            e += 1;
            i += 1.0 + (u.ln() / k.skip_log).floor();
            if !(i < ncells as f32) {
                break;
            }
            let cell = (g + i as u32 * gc) as usize;
            let share = launch_share(k, view.fb, view.veg, cell);
            if !(share > 0.0) {
                continue;
            }
            let r = launch_one(k, step, g, cell, nslots, &mut st, view, None, share);
            any |= count(r, c);
        }
    }
    any
}

struct GroupState {
    slot: u32,
    attempts: u32,
}

/// The aerodynamic launch speed in air of wind factor `factor` over roughness `z0`:
/// launch_speed_factor × f (u*/κ) ln(z_ref/z0), the plant-free [`KernelParams::launch_speed`]
/// (`SandParams::launch_speed`) with the cell's shelter and roughness; 0 where z_ref ≤ z0.
#[inline]
pub fn launch_speed_in(k: &KernelParams, factor: f32, z0: f32) -> f32 {
    if k.reference_height > z0 {
        k.launch_speed_factor * factor * k.u_star_over_kappa * (k.reference_height.ln() - z0.ln())
    } else {
        0.0
    }
}

/// Launches one grain from `cell` into the group's next free slot: an ejectum (literature
/// splash, from the impact point `ejected_at` in 1/1024 cell) or an aerodynamic launch at the
/// local wind's launch speed from a random point of the cell, kept with probability `share`
/// (the feedback's excess-stress share) × the vegetation's launch ratio.
#[allow(clippy::too_many_arguments)]
fn launch_one(k: &KernelParams, step: u32, g: u32, cell: usize, nslots: u32, st: &mut GroupState, view: &mut GroupView, ejected_at: Option<(u32, u32)>, share: f32) -> Launch {
    let ejectum = ejected_at.is_some();
    let attempt = st.attempts;
    st.attempts += 1;
    let m = k.quanta_per_grain as i32;
    if view.bed.sand_q[cell] < m {
        return Launch::None; // bare bedrock (or less than one grain's M quanta): nothing to lift
    }
    let key = hash4(k.seed, step, g, TAG_BIRTH | attempt);
    let r = |i: u32| unit_open0(hash4(key, i, 0, 0));
    let mut speed = k.launch_speed;
    if view.veg.is_none() && share < 1.0 && r(4) > share {
        return Launch::None;
    }
    if let (Some(f), false) = (view.veg, ejectum) {
        // Thinning: the local flux law's share of the uniform launch rate (0 in trunks).
        let [factor, z0, ratio, _] = f.cells[cell];
        if r(4) > ratio * share {
            return Launch::None;
        }
        // The bare rule's launch speed (the undisturbed wind at the reference height, not the
        // fed one) in the cell's sheltered, rougher air, so a plant changes launches only
        // where its wake and cover reach (test a_negligible_plant_changes_nothing_far_from_it).
        speed = launch_speed_in(k, factor, z0);
        if !(speed >= k.rest_speed) {
            return Launch::None;
        }
    }
    let Some(s) = take_slot(k, g, nslots, st, view.parts) else {
        return Launch::NoSlot;
    };
    view.bed.sand_q[cell] -= m;
    let (cx, cy) = ((cell as u32 % k.width) as f32, (cell as u32 / k.width) as f32);
    let (x, y) = match ejected_at {
        Some((ox, oy)) => ((cx + (ox as f32 + 0.5) * (1.0 / IMPACT_POINT_UNITS)) * k.cell_size, (cy + (oy as f32 + 0.5) * (1.0 / IMPACT_POINT_UNITS)) * k.cell_size),
        None => ((cx + 0.5 + (r(0) - 0.5) * 0.998) * k.cell_size, (cy + 0.5 + (r(1) - 0.5) * 0.998) * k.cell_size),
    };
    let z = surface_m(k, view.bed, cell);
    let vel = if ejectum { ejecta_velocity(k, r(5), r(2), r(3)) } else { launch_velocity(k, speed, r(2), r(3)) };
    view.parts[s] = Particle { pos: [x, y, z], flags: AIRBORNE, vel, key };
    Launch::Done
}

/// The group's next free pool slot (slots g, g + G, …), searched from where the last
/// launch of this step left off.
fn take_slot(k: &KernelParams, g: u32, nslots: u32, st: &mut GroupState, parts: &[Particle]) -> Option<usize> {
    let slot = |j: u32| (g + j * k.group_count) as usize;
    while st.slot < nslots && parts[slot(st.slot)].flags != FREE {
        st.slot += 1;
    }
    if st.slot >= nslots {
        return None;
    }
    st.slot += 1;
    Some(slot(st.slot - 1))
}

/// Which upwind edge an incoming grain crosses: the x edges with weight Ly |w_x|, the y
/// edges with Lx |w_y| (the edge length the wind crosses). True: an x edge.
#[inline]
fn inflow_on_x_edge(k: &KernelParams, r_edge: f32) -> bool {
    let (ax, ay) = (k.wind_dir_x.abs() * k.domain_y, k.wind_dir_y.abs() * k.domain_x);
    r_edge * (ax + ay) < ax
}

/// Where incoming grains enter: just inside the upwind edge [`inflow_on_x_edge`] picks, at a
/// uniform point along it.
#[inline]
pub fn inflow_point(k: &KernelParams, r_edge: f32, r_along: f32) -> (f32, f32) {
    let along = (r_along - 0.5) * 0.998 + 0.5;
    let inset = 0.001 * k.cell_size;
    if inflow_on_x_edge(k, r_edge) {
        (if k.wind_dir_x > 0.0 { inset } else { k.domain_x - inset }, along * k.domain_y)
    } else {
        (along * k.domain_x, if k.wind_dir_y > 0.0 { inset } else { k.domain_y - inset })
    }
}

/// Pool slots an incoming grain draws to find grains in flight to choose among
/// ([`inflow_source`]; ~16 candidates in [`inflow_window`]).
pub const INFLOW_DRAWS: u32 = 64;

/// The slots [0, S) an incoming grain draws from, given `in_flight` grains in the pool at
/// the start of the step: S = min(capacity, 4 n + 2 G). Each group fills its slots g + j G
/// first-free from j = 0, so its grains sit below j ≈ its count plus its count's
/// fluctuations; 4× the mean count plus 2 keeps them all in the window (a grain outside it
/// cannot be copied) while about a quarter of the window is in flight. Drawn over the whole
/// pool instead, with 1.6 % of a 2¹⁹ pool in flight, 36 % of the incoming grains found none
/// and fell back to the launch (0 % in the window: test
/// `incoming_grains_find_grains_to_copy_in_a_mostly_empty_pool`), and the flux still rose to
/// 1.11 q_sat after the edge (docs/validation.md, "Saturation length").
#[inline]
pub fn inflow_window(k: &KernelParams, in_flight: u32) -> u32 {
    in_flight.saturating_mul(4).saturating_add(k.group_count.saturating_mul(2)).min(k.capacity)
}

/// The grain in flight an incoming grain copies (a recycling inflow, as LES inflow generation
/// copies the developed flow downstream: Lund, Wu & Squires 1998): the stream crossing the
/// upwind edge of a patch of open desert is the one over the patch itself, with its whole
/// spread of hops, heights and speeds. Launching every incoming grain at one speed made their
/// first landings stop at one hop, and the bed grew a trough across the wind there (0.24 m
/// at u* 0.3 m/s; docs/validation.md). The grains crossing a line in a given time are those
/// in flight weighted by their speed across it, so the pick is among the grains in flight
/// found in [`INFLOW_DRAWS`] uniform draws over the slots [0, `window`) ([`inflow_window`]),
/// with probability ∝ that speed (weighted reservoir sampling, Chao 1982). It runs before this
/// step's launches, so every grain in flight it finds is the last step's, unchanged on both
/// backends whatever other groups do (their new incoming grains are not `AIRBORNE`). None
/// where no grain found flies across the edge (an empty field).
pub fn inflow_source(k: &KernelParams, key: u32, parts: &[Particle], window: u32, on_x_edge: bool) -> Option<usize> {
    let cap = window.min(parts.len() as u32);
    if cap == 0 {
        return None;
    }
    let (mut total, mut pick) = (0.0f32, None);
    for i in 0..INFLOW_DRAWS {
        let s = ((unit_open0(hash4(key, 8 + 2 * i, 0, 0)) * cap as f32) as u32).min(cap - 1) as usize;
        let q = &parts[s];
        if q.flags != AIRBORNE {
            continue;
        }
        // Across the edge: ±v_x or ±v_y exactly (no dot product a GPU could fuse).
        let w = if on_x_edge {
            if k.wind_dir_x > 0.0 { q.vel[0] } else { -q.vel[0] }
        } else if k.wind_dir_y > 0.0 {
            q.vel[1]
        } else {
            -q.vel[1]
        };
        if !(w > 0.0) {
            continue;
        }
        total += w;
        if unit_open0(hash4(key, 9 + 2 * i, 0, 0)) * total <= w {
            pick = Some(s);
        }
    }
    pick
}

/// One grain coming in across an open upwind edge, into the group's next free slot: a copy
/// of a grain in flight ([`inflow_source`]), or, with none to copy, a hop at the launch
/// speed (the wind's, as an aerodynamic launch) entering at a random phase. It takes no sand
/// from the bed: it is inflow (M quanta).
fn inflow_one(k: &KernelParams, step: u32, g: u32, nslots: u32, window: u32, st: &mut GroupState, view: &mut GroupView) -> Launch {
    let attempt = st.attempts;
    st.attempts += 1;
    // Its own tag: the inflow pass counts its attempts from 0, as entrain does.
    let key = hash4(k.seed, step, g, TAG_BIRTH | TAG_INFLOW | attempt);
    let r = |i: u32| unit_open0(hash4(key, i, 0, 0));
    let source = inflow_source(k, key, view.parts, window, inflow_on_x_edge(k, r(0)));
    let Some(s) = take_slot(k, g, nslots, st, view.parts) else {
        return Launch::NoSlot;
    };
    if let Some(src) = source {
        let q = view.parts[src];
        view.parts[s] = Particle { pos: q.pos, flags: ENTERING_COPY, vel: q.vel, key };
        return Launch::Done;
    }
    let (x, y) = inflow_point(k, r(0), r(1));
    let [vx, vy, vz] = launch_velocity(k, k.launch_speed, r(2), r(3));
    // The grains coming in are a stream already in flight, each crossing the edge at some
    // phase of its hop: a uniform fraction r(4) of the (drag-free) flight time 2 v_z/g since
    // its launch upwind. Started all from the bed at the edge, every incoming grain's first
    // landing fell in the same narrow band, which the bed showed as a ridge across the wind
    // ~0.25 m from the edge (and a trough behind it).
    let t = r(4) * 2.0 * vz.max(0.0) / k.gravity;
    let z_above_bed = (vz - 0.5 * k.gravity * t) * t;
    view.parts[s] = Particle { pos: [x, y, z_above_bed], flags: ENTERING, vel: [vx, vy, vz - k.gravity * t], key };
    Launch::Done
}

/// What one [`advance`] produced besides the moved grains.
#[derive(Clone, Debug)]
pub struct AdvanceOutput {
    pub counters: Counters,
    /// Slots that came to rest, for [`deposit`].
    pub resting: Vec<u32>,
    /// (cell, ejecta, impact point x, y in 1/1024 cell) asked for by impacts (literature
    /// splash), for the next [`entrain`].
    pub ejecta: Vec<(u32, u32, u32, u32)>,
    /// Σ over grains of the downwind velocity gained in flight this step (drag), in
    /// [`kernel::drag_units`], by the grain's feedback tile and height bin
    /// (tile × FEEDBACK_BINS + [`kernel::feedback_bin`]): the momentum the grains took from
    /// the wind, per grain mass. Integer, so sums are exact.
    pub drag_dv: Vec<i64>,
}

impl AdvanceOutput {
    /// Nothing yet, with drag sums for the feedback tiles of `k`.
    pub fn new(k: &KernelParams) -> Self {
        let n = (k.fb_tiles_x * k.fb_tiles_y) as usize * kernel::FEEDBACK_BINS;
        Self { counters: Counters::default(), resting: Vec::new(), ejecta: Vec::new(), drag_dv: vec![0; n] }
    }

    /// Adds the ejecta requests into the per-cell pending counts (order-independent sums,
    /// as the GPU's atomics).
    pub fn add_ejecta_to(&self, pending: &mut [u32]) {
        let nc = pending.len() / 3;
        for &(cell, n, ox, oy) in &self.ejecta {
            pending[cell as usize] += n;
            pending[nc + cell as usize] += n * ox;
            pending[2 * nc + cell as usize] += n * oy;
        }
    }
}

/// Flight, landing, rebound/splash for every airborne grain (parallel over slots; reads the
/// bed only).
pub fn advance(k: &KernelParams, step: u32, bed: &SandBed, veg: Option<&WindField>, ratios: &[f32], parts: &mut [Particle]) -> AdvanceOutput {
    let veg = veg.filter(|_| k.vegetation == 1);
    // Exact: the bed does not change within this pass.
    let tiles = BedTiles::of(bed, MARCH_SHORTCUT.load(Ordering::Relaxed));
    let tiles = &tiles;
    const CHUNK: usize = 4096;
    parts
        .par_chunks_mut(CHUNK)
        .enumerate()
        .map(|(ci, chunk)| {
            let mut out = AdvanceOutput::new(k);
            for (o, p) in chunk.iter_mut().enumerate() {
                if p.flags == AIRBORNE || p.flags == ENTERING || p.flags == ENTERING_COPY {
                    let (e, dv, bin) = advance_one(k, step, bed, tiles, veg, ratios, p, &mut out.counters);
                    if let Some(e) = e {
                        out.ejecta.push(e);
                    }
                    out.drag_dv[bin] += kernel::drag_units(dv) as i64;
                    if p.flags == RESTING {
                        out.resting.push((ci * CHUNK + o) as u32);
                    }
                }
            }
            out
        })
        .reduce(|| AdvanceOutput::new(k), |mut a, b| {
            a.counters.add(&b.counters);
            a.resting.extend(b.resting);
            a.ejecta.extend(b.ejecta);
            for (x, y) in a.drag_dv.iter_mut().zip(b.drag_dv) {
                *x += y;
            }
            a
        })
}

/// One grain, one step (the body of the WGSL `advance` entry point).
///
/// A step that ends below the bed is cut at the crossing (linear interpolation within the
/// step), so where a grain lands does not depend on dt to first order. Returns the
/// (cell, count) of ejecta the landing asks for, if any, and the downwind velocity the grain
/// gained in flight (drag only, before any impact), m s⁻¹, with the feedback tile and height
/// bin it was at (tile × FEEDBACK_BINS + bin). `ratios`: the feedback's per-tile wind ratios.
pub fn advance_one(k: &KernelParams, step: u32, bed: &SandBed, tiles: &BedTiles, veg: Option<&WindField>, ratios: &[f32], p: &mut Particle, c: &mut Counters) -> (Option<(u32, u32, u32, u32)>, f32, usize) {
    c.particle_steps += 1;
    if p.flags == ENTERING {
        p.pos[2] += surface_m(k, bed, cell_of(k, p.pos));
        p.flags = AIRBORNE;
    }
    if p.flags == ENTERING_COPY {
        // The copied grain's height above its own bed, now over the bed at the entry point.
        let h = (p.pos[2] - surface_m(k, bed, cell_of(k, p.pos))).max(0.0);
        let (x, y) = inflow_point(k, unit_open0(hash4(p.key, 0, 0, 0)), unit_open0(hash4(p.key, 1, 0, 0)));
        p.pos = [x, y, 0.0];
        p.pos[2] = surface_m(k, bed, cell_of(k, p.pos)) + h;
        p.flags = AIRBORNE;
    }
    let (p0, v0) = (p.pos, p.vel);
    let c0 = cell_of(k, p0);
    let zc0 = surface_m(k, bed, c0);
    let env = env_of(k, bed, veg, c0).at(kernel::feedback_at(k, p0[0], p0[1]));
    let (mut p1, mut v1) = kernel::flight_step(k, ratios, p0, v0, &env, k.dt);
    if !p1.iter().chain(v1.iter()).all(|x| x.is_finite()) {
        // Keep the sand: rest where the grain last was.
        c.nonfinite += 1;
        p.flags = RESTING;
        return (None, 0.0, 0);
    }
    let drag_dv = (v1[0] - v0[0]) * k.wind_dir_x + (v1[1] - v0[1]) * k.wind_dir_y;
    let bin = kernel::feedback_tile(k, p0[0], p0[1]) * kernel::FEEDBACK_BINS + kernel::feedback_bin(0.5 * (p0[2] + p1[2]) - zc0);
    let mut w1 = [fold(k, p1[0], k.domain_x), fold(k, p1[1], k.domain_y), p1[2]];
    if let Some(f) = veg {
        let cw = cell_of(k, w1);
        let pid = f.plant_of_cell[cw];
        if pid >= 0 {
            let pl = f.plants[pid as usize];
            let ox = offset(k, w1[0] - pl.x, k.domain_x);
            let oy = offset(k, w1[1] - pl.y, k.domain_y);
            let dist = (ox * ox + oy * oy).sqrt();
            if dist < pl.radius && p1[2] < surface_m(k, bed, cw) + pl.height {
                if pl.kind == 0 {
                    // Trunk: push the grain out to the cylinder and bounce its horizontal velocity
                    // off the surface normal, damped like a bed impact.
                    let (nx, ny) = if dist > 1e-6 { (ox / dist, oy / dist) } else { (-k.wind_dir_x, -k.wind_dir_y) };
                    let push = pl.radius * 1.001 - dist;
                    p1[0] += nx * push;
                    p1[1] += ny * push;
                    let vn = v1[0] * nx + v1[1] * ny;
                    if vn < 0.0 {
                        let (tx, ty) = (v1[0] - vn * nx, v1[1] - vn * ny);
                        v1[0] = tx * k.tangential_restitution - vn * k.normal_restitution * nx;
                        v1[1] = ty * k.tangential_restitution - vn * k.normal_restitution * ny;
                    }
                    c.plant_collisions += 1;
                    w1 = [fold(k, p1[0], k.domain_x), fold(k, p1[1], k.domain_y), p1[2]];
                } else {
                    // Porous canopy: trapped with probability 1 − exp(−(1 − β) s / breadth).
                    let s = kernel::length(kernel::sub(p1, p0));
                    if grain_draw(p.key, step, 3) <= 1.0 - (-pl.trap_per_m * s).exp() {
                        c.plant_traps += 1;
                        add_flux(k, p0, p1, c);
                        p.pos = [w1[0], w1[1], w1[2].max(surface_m(k, bed, cw))];
                        p.vel = [0.0; 3];
                        p.flags = RESTING;
                        return (None, drag_dv, bin);
                    }
                }
            }
        }
    }
    let zb1 = surface_bilinear(k, bed, w1[0], w1[1]);
    let hit = landing_fraction(k, bed, tiles, p0, p1, zb1, zc0);
    let landed = hit.is_some();
    if let Some(f) = hit.filter(|&f| f < 1.0) {
        p1 = kernel::add(p0, kernel::scale(kernel::sub(p1, p0), f));
        v1 = kernel::add(v0, kernel::scale(kernel::sub(v1, v0), f));
        w1 = [fold(k, p1[0], k.domain_x), fold(k, p1[1], k.domain_y), p1[2]];
    }
    add_flux(k, p0, p1, c);
    if k.open_edges == 1 && outside(k, p1) {
        // Flew out across an open edge: gone, counted (its flux inside is counted above).
        c.outflow += 1;
        p.pos = p1;
        p.vel = v1;
        p.flags = FREE;
        return (None, drag_dv, bin);
    }
    p.pos = w1;
    p.vel = v1;
    let ejecta = if landed { land_one(k, step, bed, p, c) } else { None };
    (ejecta, drag_dv, bin)
}

/// A landing: the grain at its landing point `p.pos` (folded) with its landing velocity
/// `p.vel` rebounds, rests or splashes on the bed. The CPU twin of the WGSL `impact` entry
/// point, which runs it over the grains `advance` found landing (there it is a pass of its
/// own, so its branches run only for landed grains); here [`advance_one`] calls it. Returns
/// the ejecta it asks for (cell, count, impact point x and y in 1/1024 cell).
pub fn land_one(k: &KernelParams, step: u32, bed: &SandBed, p: &mut Particle, c: &mut Counters) -> Option<(u32, u32, u32, u32)> {
    let (mut p1, mut v1) = (p.pos, p.vel);
    let mut ejecta = None;
    let cl = cell_of(k, p1);
    let (z, gx, gy) = surface_grad(k, bed, p1[0], p1[1]);
    p1[2] = z;
    // The splash meets the mean bed; the roll settles the grain on the cells under it.
    let (sx, sy) = bed_slope(k, bed, p1[0], p1[1], gx, gy);
    let n = normal_of(sx, sy);
    if kernel::dot(v1, n) < 0.0 {
        let (fate, ne) = impact_response(k, v1, n, p.key, step, bed.sand_q[cl] >= k.quanta_per_grain as i32);
        if ne > 0 {
            c.splashes += 1;
            c.ejecta_requested += ne as u64;
            ejecta = Some((cl as u32, ne, impact_point_units(k, p1[0]), impact_point_units(k, p1[1])));
        }
        match fate {
            Impact::Slide(v) => v1 = v,
            Impact::Rest => {
                c.impacts += 1;
                v1 = [0.0; 3];
                p.flags = RESTING;
                roll_downslope(k, &mut p1, gx, gy);
            }
            Impact::Rebound(v) => {
                c.impacts += 1;
                c.rebounds += 1;
                v1 = v;
            }
            Impact::Splash(v) => {
                c.impacts += 1;
                c.splashes += 1;
                v1 = v;
            }
        }
    }
    p.pos = p1;
    p.vel = v1;
    ejecta
}

/// Position within its cell of a coordinate, in 1/1024 cell (0..=1023).
#[inline]
pub fn impact_point_units(k: &KernelParams, x: f32) -> u32 {
    let f = x * k.inv_cell_size;
    ((f - kernel::floor(f)) * IMPACT_POINT_UNITS).clamp(0.0, IMPACT_POINT_UNITS - 1.0) as u32
}

/// Adds the downwind displacement of one step to the flux counters (µm, rounded).
#[inline]
fn add_flux(k: &KernelParams, p0: V3, p1: V3, c: &mut Counters) {
    let along = (p1[0] - p0[0]) * k.wind_dir_x + (p1[1] - p0[1]) * k.wind_dir_y;
    let um = kernel::floor(along * 1.0e6 + 0.5).clamp(-4_194_304.0, 4_194_304.0) as i32;
    if um >= 0 {
        c.flux_pos_um += um as u64;
    } else {
        c.flux_neg_um += (-um) as u64;
    }
}

/// Resting grains become quanta in their cell (M each, the morphological acceleration);
/// their slots are freed. Returns true if any.
/// The GPU twin scans every slot; the CPU already knows which slots came to rest.
pub fn deposit(k: &KernelParams, bed: &mut SandBed, parts: &mut [Particle], resting: &[u32], c: &mut Counters) -> bool {
    for &s in resting {
        let p = &mut parts[s as usize];
        debug_assert_eq!(p.flags, RESTING);
        bed.sand_q[cell_of(k, p.pos)] += k.quanta_per_grain as i32;
        p.flags = FREE;
    }
    c.deposits += resting.len() as u64;
    !resting.is_empty()
}

/// Sand (quanta) that edge (from → to) carries in one collapse iteration: the excess over the
/// repose step, distance-weighted, floor-divided (exact integer maths, identical on both
/// sides of the edge), and at most an eighth of the giver's sand so no cell goes negative.
#[inline]
pub fn edge_flux(h_from: i32, h_to: i32, s_from: i32, allowed: i32, w: i32) -> i32 {
    let ex = h_from - h_to - allowed;
    if ex <= 0 {
        return 0;
    }
    let f = (ex / COLLAPSE_DEN) * w + ((ex % COLLAPSE_DEN) * w) / COLLAPSE_DEN;
    f.min(s_from / 8)
}

/// The eight neighbour offsets: N4 first, then diagonals.
pub const N8: [(i32, i32); 8] = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1)];

/// Net collapse change of cell i (the WGSL `collapse_flux` body).
#[inline]
pub fn collapse_delta(k: &KernelParams, bed: &SandBed, veg: Option<&WindField>, i: usize) -> i32 {
    let w = k.width as i32;
    collapse_delta_at(k, bed, veg, i as i32 % w, i as i32 / w)
}

/// [`collapse_delta`] of the cell at column `x`, row `y`: neighbours wrapped by compares, as
/// in the WGSL (the remainders the cell index needs otherwise took a third of a CPU
/// collapse iteration).
#[inline]
fn collapse_delta_at(k: &KernelParams, bed: &SandBed, veg: Option<&WindField>, x: i32, y: i32) -> i32 {
    let (w, h) = (k.width as i32, k.height as i32);
    let i = (y * w + x) as usize;
    if is_trunk(veg, i) {
        return 0; // paper 2.2.2: no sand moves into or out of a trunk
    }
    let hi = bed.surface_q(i);
    let si = bed.sand_q[i];
    let mut net = 0;
    let open = k.open_edges == 1;
    for (n, (dx, dy)) in N8.iter().enumerate() {
        let (jx, jy) = (x + dx, y + dy);
        if open && (jx < 0 || jx >= w || jy < 0 || jy >= h) {
            continue; // no avalanche across an open edge
        }
        let j = (wrap_index(jy, h) * w + wrap_index(jx, w)) as usize;
        if is_trunk(veg, j) {
            continue;
        }
        let (allowed, wt) = if n < 4 { (k.allowed_axis_q, COLLAPSE_W_AXIS) } else { (k.allowed_diag_q, COLLAPSE_W_DIAG) };
        let hj = bed.surface_q(j);
        net += edge_flux(hj, hi, bed.sand_q[j], allowed, wt) - edge_flux(hi, hj, si, allowed, wt);
    }
    net
}

/// One conservative collapse iteration over the whole bed; returns Σ |net change| (quanta).
pub fn collapse(k: &KernelParams, bed: &mut SandBed, veg: Option<&WindField>, delta: &mut Vec<i32>) -> u64 {
    let veg = veg.filter(|_| k.vegetation == 1);
    delta.resize(bed.cell_count(), 0);
    {
        let b: &SandBed = bed;
        // Whole rows per chunk (~4 096 cells), so each cell's column and row are counted,
        // not divided out.
        let w = k.width as usize;
        let rows = (4096 / w).max(1);
        delta.par_chunks_mut(rows * w).enumerate().for_each(|(ci, chunk)| {
            for (r, row) in chunk.chunks_mut(w).enumerate() {
                let y = (ci * rows + r) as i32;
                for (x, d) in row.iter_mut().enumerate() {
                    *d = collapse_delta_at(k, b, veg, x as i32, y);
                }
            }
        });
    }
    let mut moved = 0u64;
    for (s, d) in bed.sand_q.iter_mut().zip(delta.iter()) {
        *s += *d;
        moved += d.unsigned_abs() as u64;
    }
    moved
}
