//! The per-run constants block shared with WGSL (`KernelParams` in `sand_common.wgsl`),
//! and the f32 flight/impact maths that both backends run.
//!
//! Only 4-byte scalars, bound as a read-only storage buffer: the Rust and WGSL layouts are
//! the same field by field, with no padding rules to get wrong.

use crate::params::{DragLaw, SandParams};
use crate::physics;
use bytemuck::{Pod, Zeroable};

/// Constants of one run, as f32/u32, identical on CPU and GPU.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct KernelParams {
    pub width: u32,
    pub height: u32,
    pub cell_count: u32,
    pub capacity: u32,
    pub group_count: u32,
    pub seed: u32,
    pub integrator: u32,
    pub drag_law: u32,
    pub cell_size: f32,
    pub inv_cell_size: f32,
    pub domain_x: f32,
    pub domain_y: f32,
    pub quantum_m: f32,
    pub dt: f32,
    pub gravity: f32,
    pub u_star_over_kappa: f32,
    pub z0: f32,
    pub wind_dir_x: f32,
    pub wind_dir_y: f32,
    /// 0.75 ρa / (ρs d): quadratic drag acceleration = k C_D |ΔV| ΔV.
    pub drag_k: f32,
    /// d / ν, so Re = |ΔV| × this.
    pub re_per_speed: f32,
    /// 1/σ for the linear drag law.
    pub inv_response_time: f32,
    /// Expected launches per cell per step (0 when u* ≤ u*t).
    pub launch_prob: f32,
    pub launch_speed: f32,
    pub angle_min: f32,
    pub angle_span: f32,
    pub lateral_spread: f32,
    pub normal_restitution: f32,
    pub tangential_restitution: f32,
    pub rest_speed: f32,
    pub max_launches_per_cell: u32,
    pub allowed_axis_q: i32,
    pub allowed_diag_q: i32,
    /// ln(1 − frac(launch_prob)), for geometric skipping over cells (computed in f64).
    pub skip_log: f32,
    /// Rebound probability P = max × (1 − exp(−rate × v_impact)).
    pub rebound_max: f32,
    pub rebound_rate: f32,
    /// drag_k / re_per_speed: drag rate = this × f(Re) with f = C_D·Re from the table.
    pub drag_k_over_re: f32,
    /// 1: quadratic drag from the C_D·Re table (see [`drag_table`]); 0: Cheng's formula.
    pub use_drag_table: u32,
    /// 1 when a baked wind field (plants) is bound; 0: uniform wind, nothing else is read.
    pub vegetation: u32,
    pub plant_count: u32,
    pub reference_height: f32,
    pub launch_speed_factor: f32,
    /// 0: paper splash; 1: literature splash with ejecta (see [`crate::params::SplashModel`]).
    pub splash_model: u32,
    /// Mean ejecta per impact per m s⁻¹ of impact speed: a / √(g d).
    pub ejecta_per_speed: f32,
    pub ejecta_speed_mean: f32,
    pub ejecta_speed_max: f32,
    pub ejecta_angle_min: f32,
    pub ejecta_angle_span: f32,
    pub ejecta_lateral_spread: f32,
    /// 1: the wind feels the grains (Owen feedback, see `sim::FeedbackState`); 0: undisturbed.
    pub feedback: u32,
    pub u_star: f32,
    pub air_density: f32,
    /// Fluid threshold u*t: aerodynamic launches need the bed's fluid shear above it.
    pub fluid_threshold: f32,
    /// Pa per unit of the drag sums (1e-6 m s⁻¹ per grain): m_quantum × 1e-6 / (dt × area).
    pub feedback_tau_scale: f32,
    /// dt / feedback_relaxation_s (≤ 1).
    pub feedback_alpha: f32,
    /// ln z0 of the scene's roughness length (the log wind takes ln z − ln z0, so one log per
    /// wind evaluation serves the profile and the feedback ratio).
    pub ln_z0: f32,
    /// Largest downslope roll of a grain that comes to rest, m (0: none).
    pub roll_length: f32,
    /// 1 / tan(repose angle): the roll is `roll_length` × slope × this, capped at 1.
    pub inv_tan_repose: f32,
    /// Gaussian width of the bed orientation an impact meets, in cells (under 1: the
    /// bilinear slope of the four cells under it; see [`crate::passes::bed_slope`]).
    pub slope_width_cells: f32,
    /// Mean squared ejection speed E[min(v, v_max)²] of the ejecta's speed distribution,
    /// m² s⁻²: the splash energy budget's cost per ejectum.
    pub ejecta_energy: f32,
    /// Half-width of the out-of-plane turn of a rebound, rad.
    pub rebound_lateral_spread: f32,
    /// Quanta a grain takes from / gives to the bed: the morphological acceleration M.
    pub quanta_per_grain: u32,
    /// 1 = open edges (`Edges::Open`): grains that leave are gone, lookups clamp at the edge.
    pub open_edges: u32,
    /// Expected incoming grains per step across the upwind edges (open edges; 0 = none).
    pub inflow_per_step: f32,
    /// Wind-feedback tiles along x and y (1 × 1: the field's mean), and tiles per metre.
    pub fb_tiles_x: u32,
    pub fb_tiles_y: u32,
    pub fb_scale_x: f32,
    pub fb_scale_y: f32,
    /// The largest baked wind factor a cell can have: 1, or
    /// [`crate::vegetation::MAX_WIND_FACTOR`] with a trunk's near field (the launch gate's
    /// bound on a cell's fed shear over its feedback tile's).
    pub max_cell_factor: f32,
    /// Initial wind-speed ratio U_fed/U_undisturbed at the profile heights z_j =
    /// FEEDBACK_Z_MIN_M × FEEDBACK_BIN_RATIO^j (1). The live ratios are per feedback tile
    /// (`feedback::FeedbackState::wind_ratio`; the GPU's stats buffer).
    pub wind_ratio: [f32; FEEDBACK_BINS],
}

/// Height bins of the wind feedback: geometric from 0.2 mm, ratio 1.3, 32 edges (to 0.9 m).
pub const FEEDBACK_BINS: usize = 32;
pub const FEEDBACK_Z_MIN_M: f32 = 2.0e-4;
pub const FEEDBACK_BIN_RATIO: f32 = 1.3;

/// floor(x) without a libm call: baseline x86-64 has no SSE4.1 `roundss`, so `f32::floor`
/// is a function call (measured: 10 % of the CPU backend's time). Exact for every f32 (values
/// of magnitude ≥ 2²³ are integers already; NaN and ±∞ pass through), the same as WGSL's
/// `floor` except for the sign of −0.
#[inline(always)]
pub fn floor(x: f32) -> f32 {
    if !(x.abs() < 8_388_608.0) {
        return x;
    }
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

/// Per-grain drag sample in fixed point (1e-6 m s⁻¹, clamped to ±20 m s⁻¹ so 64 of them fit
/// an i32 workgroup sum on the GPU).
#[inline]
pub fn drag_units(dv: f32) -> i32 {
    floor(dv * 1.0e6 + 0.5).clamp(-2.0e7, 2.0e7) as i32
}

/// Height bin of a grain `z` above the bed (0 below the first edge, clamped at the top).
#[inline]
pub fn feedback_bin(z: f32) -> usize {
    if z <= FEEDBACK_Z_MIN_M {
        return 0;
    }
    let t = (z / FEEDBACK_Z_MIN_M).ln() * (1.0 / FEEDBACK_BIN_RATIO.ln());
    (floor(t) as usize).min(FEEDBACK_BINS - 1)
}

/// Where a point sits among the wind-feedback tiles: the four tiles around it (periodic
/// wrap, or clamped at open edges) and their bilinear weights between tile centres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeedbackAt {
    pub tile: [u32; 4],
    pub w: [f32; 4],
}

impl FeedbackAt {
    /// The one tile of a mean-field feedback.
    pub const SINGLE: Self = Self { tile: [0; 4], w: [1.0, 0.0, 0.0, 0.0] };
}

/// [`FeedbackAt`] of the horizontal point (x, y) (inside the field).
#[inline]
pub fn feedback_at(k: &KernelParams, x: f32, y: f32) -> FeedbackAt {
    if k.fb_tiles_x * k.fb_tiles_y == 1 {
        return FeedbackAt::SINGLE;
    }
    let (nx, ny) = (k.fb_tiles_x as i32, k.fb_tiles_y as i32);
    let fx = x * k.fb_scale_x - 0.5;
    let fy = y * k.fb_scale_y - 0.5;
    let (ix, iy) = (floor(fx), floor(fy));
    let (tx, ty) = (fx - ix, fy - iy);
    let (ix, iy) = (ix as i32, iy as i32);
    let tile = |i: i32, n: i32| crate::passes::edge_index(k, i, n) as u32; // the bed's edge rule
    let (x0, x1) = (tile(ix, nx), tile(ix + 1, nx));
    let (y0, y1) = (tile(iy, ny) * nx as u32, tile(iy + 1, ny) * nx as u32);
    FeedbackAt { tile: [y0 + x0, y0 + x1, y1 + x0, y1 + x1], w: [(1.0 - tx) * (1.0 - ty), tx * (1.0 - ty), (1.0 - tx) * ty, tx * ty] }
}

/// The tile a point lies in (where a grain's drag is counted).
#[inline]
pub fn feedback_tile(k: &KernelParams, x: f32, y: f32) -> usize {
    let tx = floor(x * k.fb_scale_x).clamp(0.0, (k.fb_tiles_x - 1) as f32) as u32;
    let ty = floor(y * k.fb_scale_y).clamp(0.0, (k.fb_tiles_y - 1) as f32) as u32;
    (ty * k.fb_tiles_x + tx) as usize
}

/// The wind-speed ratio at ln z for a grain at `fa`, from the per-tile ratio table `ratios`
/// (tile t's bins at t × FEEDBACK_BINS): linear in ln z between the bin edges, bilinear
/// between tile centres.
#[inline]
pub fn wind_ratio_at_ln(ratios: &[f32], fa: &FeedbackAt, ln_z: f32) -> f32 {
    let t = (ln_z - FEEDBACK_Z_MIN_M.ln()) * (1.0 / FEEDBACK_BIN_RATIO.ln());
    let (i, f) = if t <= 0.0 {
        (0, 0.0)
    } else {
        let j = floor(t);
        if j >= (FEEDBACK_BINS - 1) as f32 { (FEEDBACK_BINS - 1, 0.0) } else { (j as usize, t - j) }
    };
    let at = |tile: u32| {
        let b = tile as usize * FEEDBACK_BINS + i;
        if f == 0.0 { ratios[b] } else { ratios[b] + f * (ratios[b + 1] - ratios[b]) }
    };
    if ratios.len() == FEEDBACK_BINS {
        return at(0);
    }
    at(fa.tile[0]) * fa.w[0] + at(fa.tile[1]) * fa.w[1] + at(fa.tile[2]) * fa.w[2] + at(fa.tile[3]) * fa.w[3]
}

/// Entries and spacing of the drag table f(Re) = C_D(Re)·Re (Cheng), Re in [0, 1023.75].
pub const DRAG_TABLE_LEN: usize = 4096;
pub const DRAG_TABLE_DRE: f32 = 0.25;

/// f(Re) = C_D(Re)·Re at Re = i·ΔRe, computed in f64. f is smooth and finite at Re = 0 (f → 24),
/// so linear interpolation in Re is accurate (max relative error 1.2×10⁻⁴, see tests), and it
/// replaces two logs and three exps per grain step. Shared with the GPU as a storage buffer.
pub fn drag_table() -> &'static [f32] {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        (0..DRAG_TABLE_LEN)
            .map(|i| {
                let re = i as f64 * DRAG_TABLE_DRE as f64;
                if i == 0 { 24.0 } else { (physics::cheng_drag_coefficient(re) * re) as f32 }
            })
            .collect()
    })
}

/// Sand quanta per cell beyond which the integer collapse maths could overflow.
pub const MAX_COLUMN_QUANTA: i64 = 1 << 30;

/// Collapse flux weights: per-edge move = floor(excess × W / DEN), distance-weighted like
/// paper eq. 5 (1 for N4, 1/√2 for diagonals) and normalised by twice the total weight
/// (4 + 2√2), so the eight edges together can never overshoot (no oscillation).
pub const COLLAPSE_W_AXIS: i32 = 10_000;
pub const COLLAPSE_W_DIAG: i32 = 7_071;
pub const COLLAPSE_DEN: i32 = 2 * (4 * COLLAPSE_W_AXIS + 4 * COLLAPSE_W_DIAG);

impl KernelParams {
    /// Builds the kernel constants; `launch_prob` comes from the flux-law calibration.
    pub fn new(p: &SandParams, launch_prob: f64) -> Self {
        let a = &p.advanced;
        let m = &a.materials;
        let d = p.grain_diameter_m;
        let dir = p.wind_direction_deg.to_radians();
        let (ax, dg) = p.allowed_step_quanta();
        let tau = a.linear_response_time_s.unwrap_or_else(|| physics::default_response_time(d, m));
        Self {
            width: p.width,
            height: p.height,
            cell_count: p.cell_count() as u32,
            capacity: p.max_particles,
            group_count: p.group_count(),
            seed: crate::rng::fold_seed(p.seed),
            integrator: a.integrator.code(),
            drag_law: match a.drag_law {
                DragLaw::Quadratic => 0,
                DragLaw::Linear => 1,
            },
            cell_size: p.cell_size_m as f32,
            inv_cell_size: (1.0 / p.cell_size_m) as f32,
            domain_x: (p.width as f64 * p.cell_size_m) as f32,
            domain_y: (p.height as f64 * p.cell_size_m) as f32,
            quantum_m: a.sand_quantum_m as f32,
            dt: p.dt_s as f32,
            gravity: physics::GRAVITY as f32,
            u_star_over_kappa: (p.friction_velocity_m_s / physics::KARMAN) as f32,
            z0: p.z0() as f32,
            wind_dir_x: dir.cos() as f32,
            wind_dir_y: dir.sin() as f32,
            drag_k: (0.75 * m.air_density_kg_m3 / (m.grain_density_kg_m3 * d)) as f32,
            re_per_speed: (d / m.air_kinematic_viscosity_m2_s) as f32,
            inv_response_time: (1.0 / tau) as f32,
            launch_prob: launch_prob as f32,
            launch_speed: p.launch_speed() as f32,
            angle_min: a.launch_angle_min_deg.to_radians() as f32,
            angle_span: (a.launch_angle_max_deg - a.launch_angle_min_deg).to_radians() as f32,
            lateral_spread: a.lateral_spread_deg.to_radians() as f32,
            normal_restitution: a.normal_restitution as f32,
            tangential_restitution: a.tangential_restitution as f32,
            rest_speed: a.rest_speed_m_s as f32,
            max_launches_per_cell: a.max_launches_per_cell_step,
            allowed_axis_q: ax,
            allowed_diag_q: dg,
            skip_log: {
                let frac = launch_prob - launch_prob.floor();
                if frac > 0.0 { (-frac).ln_1p() as f32 } else { 0.0 }
            },
            rebound_max: a.rebound_probability_max as f32,
            rebound_rate: a.rebound_probability_rate_s_m as f32,
            drag_k_over_re: (0.75 * m.air_density_kg_m3 / (m.grain_density_kg_m3 * d) * m.air_kinematic_viscosity_m2_s / d) as f32,
            use_drag_table: u32::from(a.drag_table),
            vegetation: 0,
            plant_count: 0,
            reference_height: a.reference_height_m as f32,
            launch_speed_factor: a.launch_speed_factor as f32,
            splash_model: match a.splash {
                crate::params::SplashModel::Paper => 0,
                crate::params::SplashModel::Literature => 1,
            },
            ejecta_per_speed: (a.ejecta_coefficient / (physics::GRAVITY * d).sqrt()) as f32,
            ejecta_speed_mean: a.ejecta_speed_mean_m_s as f32,
            ejecta_speed_max: a.ejecta_speed_max_m_s as f32,
            ejecta_angle_min: a.ejecta_angle_min_deg.to_radians() as f32,
            ejecta_angle_span: (a.ejecta_angle_max_deg - a.ejecta_angle_min_deg).to_radians() as f32,
            ejecta_lateral_spread: a.ejecta_lateral_spread_deg.to_radians() as f32,
            feedback: u32::from(a.wind_feedback),
            u_star: p.friction_velocity_m_s as f32,
            air_density: m.air_density_kg_m3 as f32,
            fluid_threshold: p.threshold() as f32,
            // Per tile: the tile's area is the field's over the tile count.
            feedback_tau_scale: (p.quantum_mass_kg() * 1.0e-6 * (p.feedback_tiles().0 * p.feedback_tiles().1) as f64
                / (p.dt_s * p.width as f64 * p.height as f64 * p.cell_size_m * p.cell_size_m)) as f32,
            feedback_alpha: (p.dt_s / a.feedback_relaxation_s).min(1.0) as f32,
            ln_z0: (p.z0() as f32).ln(),
            roll_length: (a.rest_roll_length_grains * d) as f32,
            inv_tan_repose: (1.0 / p.repose_angle_deg.to_radians().tan()) as f32,
            slope_width_cells: (a.bed_slope_width_grains * d / p.cell_size_m) as f32,
            ejecta_energy: {
                // E[min(X, c)²] for X exponential with mean μ: 2μ²(1 − e^{−c/μ}(1 + c/μ)).
                let (mu, c) = (a.ejecta_speed_mean_m_s, a.ejecta_speed_max_m_s);
                (2.0 * mu * mu * (1.0 - (-c / mu).exp() * (1.0 + c / mu))) as f32
            },
            rebound_lateral_spread: a.rebound_lateral_spread_deg.to_radians() as f32,
            quanta_per_grain: a.morphological_acceleration,
            fb_tiles_x: p.feedback_tiles().0,
            fb_tiles_y: p.feedback_tiles().1,
            fb_scale_x: (p.feedback_tiles().0 as f64 / (p.width as f64 * p.cell_size_m)) as f32,
            fb_scale_y: (p.feedback_tiles().1 as f64 / (p.height as f64 * p.cell_size_m)) as f32,
            open_edges: u32::from(a.edges == crate::params::Edges::Open),
            inflow_per_step: p.inflow_grains_per_step().min(1.0e9) as f32,
            max_cell_factor: 1.0,
            wind_ratio: [1.0; FEEDBACK_BINS],
        }
    }
}

/// A 3-vector of f32 with the few operations the kernels need (mirrors WGSL `vec3<f32>`).
pub type V3 = [f32; 3];

#[inline]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn scale(a: V3, s: f32) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn length(a: V3) -> f32 {
    dot(a, a).sqrt()
}
/// a × b in the order WGSL's `cross` computes it.
#[inline]
pub fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// The air a grain flies in: the bed height under it, and the local wind-speed factor and
/// roughness length (1 and the scene's z0 without plants).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindEnv {
    pub z_bed: f32,
    pub factor: f32,
    pub z0: f32,
    /// ln z0.
    pub ln_z0: f32,
    /// Where the grain is among the feedback tiles.
    pub fb: FeedbackAt,
}

impl WindEnv {
    /// Uniform wind over a bed at `z_bed`.
    pub fn bare(k: &KernelParams, z_bed: f32) -> Self {
        Self { z_bed, factor: 1.0, z0: k.z0, ln_z0: k.ln_z0, fb: FeedbackAt::SINGLE }
    }

    /// The wind over a bed at `z_bed` with a local speed factor and roughness length.
    pub fn local(z_bed: f32, factor: f32, z0: f32) -> Self {
        Self { z_bed, factor, z0, ln_z0: z0.ln(), fb: FeedbackAt::SINGLE }
    }

    /// The same air at a place among the feedback tiles.
    pub fn at(self, fb: FeedbackAt) -> Self {
        Self { fb, ..self }
    }
}

/// Log-profile wind speed at height `z` above the bed; zero at and below z0. One log serves
/// the profile and the feedback ratio (`ratios`: the per-tile table, see
/// [`wind_ratio_at_ln`]).
#[inline]
pub fn wind_speed(k: &KernelParams, ratios: &[f32], env: &WindEnv, z: f32) -> f32 {
    if z > env.z0 {
        let ln_z = z.ln();
        let u = env.factor * k.u_star_over_kappa * (ln_z - env.ln_z0);
        if k.feedback == 1 { u * wind_ratio_at_ln(ratios, &env.fb, ln_z) } else { u }
    } else {
        0.0
    }
}

/// Wind vector at height `z` above the bed (horizontal, along the wind direction).
#[inline]
pub fn wind_at(k: &KernelParams, ratios: &[f32], env: &WindEnv, z: f32) -> V3 {
    let u = wind_speed(k, ratios, env, z);
    [u * k.wind_dir_x, u * k.wind_dir_y, 0.0]
}

/// Cheng (2009) sphere drag coefficient in f32.
#[inline]
pub fn cheng_cd(re: f32) -> f32 {
    let re = re.max(1e-6);
    // powf written as exp/ln: the same maths as WGSL's pow, and faster than libm's powf.
    let a = (0.43 * (1.0 + 0.27 * re).ln()).exp();
    let b = (0.38 * re.ln()).exp();
    24.0 / re * a + 0.47 * (1.0 - (-0.04 * b).exp())
}

/// Drag relaxation rate 1/τ (s⁻¹) at relative speed `s`.
#[inline]
pub fn drag_rate(k: &KernelParams, s: f32) -> f32 {
    if k.drag_law == 1 {
        return k.inv_response_time;
    }
    let re = s * k.re_per_speed;
    let x = re * (1.0 / DRAG_TABLE_DRE);
    if k.use_drag_table == 1 && x < (DRAG_TABLE_LEN - 1) as f32 {
        let t = drag_table();
        let i = floor(x);
        let j = i as usize;
        let f = t[j] + (x - i) * (t[j + 1] - t[j]);
        return k.drag_k_over_re * f;
    }
    k.drag_k * cheng_cd(re) * s
}

/// Acceleration of a grain with velocity `v` in wind `u`.
#[inline]
pub fn accel(k: &KernelParams, v: V3, u: V3) -> V3 {
    let rel = sub(u, v);
    let r = drag_rate(k, length(rel));
    let mut a = scale(rel, r);
    a[2] -= k.gravity;
    a
}

/// φ(x) = (1 − e^{−x})/x and ψ(x) = (x − 1 + e^{−x})/x², with series for small x.
#[inline]
pub fn phi_psi(x: f32) -> (f32, f32) {
    if x < 1e-2 {
        let phi = 1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0));
        let psi = 0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x / 120.0));
        (phi, psi)
    } else {
        let e = (-x).exp();
        ((1.0 - e) / x, (x - 1.0 + e) / (x * x))
    }
}

/// Advances one grain by `dt` in the air `env` (the wind is measured from `env.z_bed`).
/// Returns the new position and velocity.
pub fn flight_step(k: &KernelParams, ratios: &[f32], p: V3, v: V3, env: &WindEnv, dt: f32) -> (V3, V3) {
    let z_bed = env.z_bed;
    match k.integrator {
        0 => {
            // Paper eq. 3a/3b.
            let a = accel(k, v, wind_at(k, ratios, env, p[2] - z_bed));
            let v1 = add(v, scale(a, dt));
            (add(p, scale(v1, dt)), v1)
        }
        2 => {
            let f = |pp: V3, vv: V3| accel(k, vv, wind_at(k, ratios, env, pp[2] - z_bed));
            let a1 = f(p, v);
            let (p2, v2) = (add(p, scale(v, 0.5 * dt)), add(v, scale(a1, 0.5 * dt)));
            let a2 = f(p2, v2);
            let (p3, v3) = (add(p, scale(v2, 0.5 * dt)), add(v, scale(a2, 0.5 * dt)));
            let a3 = f(p3, v3);
            let (p4, v4) = (add(p, scale(v3, dt)), add(v, scale(a3, dt)));
            let a4 = f(p4, v4);
            let dp = add(add(v, scale(add(v2, v3), 2.0)), v4);
            let dv = add(add(a1, scale(add(a2, a3), 2.0)), a4);
            (add(p, scale(dp, dt / 6.0)), add(v, scale(dv, dt / 6.0)))
        }
        _ => {
            // Exponential step: wind frozen at the predicted mid-step height, drag rate frozen
            // at the current relative speed; exact solution of dv/dt = (U − v)/τ + g.
            let z_mid = p[2] - z_bed + 0.5 * v[2] * dt;
            let u = wind_at(k, ratios, env, z_mid);
            let rate = drag_rate(k, length(sub(u, v)));
            let x = rate * dt;
            let (phi, psi) = phi_psi(x);
            let e = 1.0 - x * phi; // e^{−x} without a second exp
            let g = [0.0, 0.0, -k.gravity];
            let v1 = add(add(scale(v, e), scale(u, 1.0 - e)), scale(g, dt * phi));
            let p1 = add(add(add(p, scale(u, dt)), scale(sub(v, u), dt * phi)), scale(g, dt * dt * psi));
            (p1, v1)
        }
    }
}

/// REFERENCE item 3 reference trajectories: (d mm, u* m/s, v0 m/s, hop length m, peak
/// height cm, flight time s, impact speed m/s).
pub const REFERENCE_TRAJECTORIES: [(f64, f64, f64, f64, f64, f64, f64); 10] = [
    (0.15, 0.3, 1.0, 0.312, 1.28, 0.101, 4.26),
    (0.15, 0.4, 0.5, 0.137, 0.40, 0.056, 3.79),
    (0.15, 0.4, 1.0, 0.406, 1.22, 0.098, 5.73),
    (0.15, 0.4, 2.0, 1.001, 3.49, 0.167, 7.43),
    (0.15, 0.5, 1.0, 0.502, 1.17, 0.096, 7.23),
    (0.25, 0.3, 1.0, 0.251, 1.63, 0.114, 3.20),
    (0.25, 0.4, 0.5, 0.092, 0.47, 0.060, 2.44),
    (0.25, 0.4, 1.0, 0.329, 1.58, 0.112, 4.35),
    (0.25, 0.4, 2.0, 0.966, 4.99, 0.200, 6.50),
    (0.25, 0.5, 1.0, 0.410, 1.53, 0.110, 5.55),
];

/// Flies the REFERENCE item 3 setup: a grain starts at z = d with speed v0 at 40° in the
/// undisturbed wind and flies until it falls back to z = d (linear interpolation to the
/// crossing). Returns [hop length m, peak height m, flight time s, impact speed m/s], or None
/// if the integrator blew up or the flight exceeded 10 s.
pub fn reference_hop(k: &KernelParams, d: f32, v0: f32, dt: f32) -> Option<[f64; 4]> {
    let a = 40f32.to_radians();
    let (mut p, mut v) = ([0.0f32, 0.0, d], [v0 * a.cos(), 0.0, v0 * a.sin()]);
    let (mut t, mut peak) = (0.0f64, d);
    loop {
        let (p1, v1) = flight_step(k, &k.wind_ratio, p, v, &WindEnv::bare(k, 0.0), dt);
        if !p1.iter().chain(v1.iter()).all(|x| x.is_finite()) || t > 10.0 {
            return None;
        }
        t += dt as f64;
        if p1[2] <= d && v1[2] < 0.0 {
            let f = (p[2] - d) / (p[2] - p1[2]);
            let x = p[0] + f * (p1[0] - p[0]);
            let vi = add(v, scale(sub(v1, v), f));
            return Some([x as f64, peak as f64, t - dt as f64 * (1.0 - f as f64), length(vi) as f64]);
        }
        p = p1;
        v = v1;
        peak = peak.max(p[2]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Integrator;

    fn params(d: f64, u_star: f64, integ: Integrator) -> KernelParams {
        let mut p = SandParams { grain_diameter_m: d, friction_velocity_m_s: u_star, ..Default::default() };
        p.advanced.integrator = integ;
        KernelParams::new(&p, 0.0)
    }

    #[test]
    fn settling_speed_after_one_second_matches_cheng() {
        for (d, ws) in [(0.15e-3, 1.00f32), (0.25e-3, 1.84)] {
            for integ in [Integrator::Exponential, Integrator::Rk4, Integrator::ExplicitEuler] {
                let k = params(d, 0.0, integ);
                let (mut p, mut v) = ([0.0f32, 0.0, 100.0], [0.0f32; 3]);
                for _ in 0..1000 {
                    (p, v) = flight_step(&k, &k.wind_ratio, p, v, &WindEnv::bare(&k, 0.0), 1e-3);
                }
                let s = length(v);
                assert!((s - ws).abs() / ws < 0.02, "{integ:?} d={d}: {s} vs {ws}");
            }
        }
    }

    #[test]
    fn reference_trajectories_within_3_percent() {
        let table = REFERENCE_TRAJECTORIES;
        for integ in [Integrator::Rk4, Integrator::Exponential] {
            for &(dmm, us, v0, l, h, t, vi) in &table {
                let d = dmm * 1e-3;
                let k = params(d, us, integ);
                let [gl, gh, gt, gv] = reference_hop(&k, d as f32, v0 as f32, 1e-4).expect("finite hop");
                let ok = |a: f64, b: f64| ((a - b) / b).abs() < 0.03;
                assert!(ok(gl, l) && ok(gh * 100.0, h) && ok(gv, vi) && ok(gt, t),
                    "{integ:?} d={dmm} u*={us} v0={v0}: L {gl} vs {l}, H {} vs {h}, T {gt} vs {t}, v {gv} vs {vi}", gh * 100.0);
            }
        }
    }

    #[test]
    fn exponential_step_is_finite_for_any_dt() {
        let k = params(0.15e-3, 3.0, Integrator::Exponential);
        for dt in [1e-5f32, 1e-3, 0.1, 1.0, 10.0] {
            let (mut p, mut v) = ([0.0f32, 0.0, 0.01], [50.0f32, 0.0, 20.0]);
            for _ in 0..100 {
                (p, v) = flight_step(&k, &k.wind_ratio, p, v, &WindEnv::bare(&k, 0.0), dt);
                assert!(p.iter().chain(v.iter()).all(|x| x.is_finite()), "dt={dt}");
                // Never faster than the wind plus free fall over the step allows.
                assert!(length(v) < 1e4);
            }
        }
    }

    #[test]
    fn drag_table_matches_cheng() {
        let mut worst = 0.0f64;
        for i in 1..40_000 {
            let re = i as f64 * 0.0255;
            let x = (re / DRAG_TABLE_DRE as f64) as f32;
            let t = drag_table();
            let j = x.floor() as usize;
            let f = t[j] as f64 + (x as f64 - j as f64) * (t[j + 1] as f64 - t[j] as f64);
            let exact = physics::cheng_drag_coefficient(re) * re;
            worst = worst.max((f / exact - 1.0).abs());
        }
        assert!(worst < 2e-4, "worst relative error {worst}");
    }

    #[test]
    fn halving_dt_converges() {
        // REFERENCE: d = 0.2 mm, u* = 0.4, v0 = 1: L changes < 1 % when halving dt below 1 ms.
        let k = params(0.2e-3, 0.4, Integrator::Exponential);
        let l1 = reference_hop(&k, 0.2e-3, 1.0, 1e-3).unwrap()[0];
        let l2 = reference_hop(&k, 0.2e-3, 1.0, 5e-4).unwrap()[0];
        assert!(((l1 - l2) / l2).abs() < 0.01, "{l1} {l2}");
    }
}
