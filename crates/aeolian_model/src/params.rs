//! Simulation parameters (with units in the names), their validation, and the derived
//! per-run constants both backends use.

use crate::physics::{self, FluxLaw, Materials, ThresholdLaw};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Drag law for grains in flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum DragLaw {
    /// Paper eq. 1b, F = B |ΔV| ΔV, with C_D(Re) from Cheng (2009) instead of a constant B.
    #[default]
    Quadratic,
    /// Paper eq. 2 (Herrmann), a = ΔV/σ, σ = `linear_response_time_s` (default w_s/g).
    Linear,
}

/// Time integrator for grain flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Integrator {
    /// Paper eq. 3: v += a(v) dt, then p += v dt. Unstable for dt ≳ 2 τ; kept as the baseline.
    ExplicitEuler,
    /// Exponential (drag-relaxation) step: exact for the drag frozen over the step, stable and
    /// finite for any dt. The wind is taken at the step's predicted mid height.
    #[default]
    Exponential,
    /// Classical 4th-order Runge–Kutta with the wind re-evaluated at each stage: the accuracy
    /// reference (needs small dt).
    Rk4,
}

impl Integrator {
    /// Code passed to the kernels.
    pub fn code(self) -> u32 {
        match self {
            Integrator::ExplicitEuler => 0,
            Integrator::Exponential => 1,
            Integrator::Rk4 => 2,
        }
    }
}

/// What an energetic impact does to the bed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum SplashModel {
    /// Paper 2.1.3: the impactor rebounds (damped wall bounce) or stops and ejects exactly one
    /// bed grain that leaves with its momentum. Net bed change zero: no reptation, no ripples.
    /// With `wind_feedback: false` this is the "calibrated" mode whose flux equals the law.
    Paper,
    /// Literature splash (REFERENCE item 4): the impactor rebounds with probability
    /// 0.96(1 − e^{−v/(1 m/s)}) (Kok & Renno 2009) with a restitution fitted to sand-on-sand
    /// measurements in Beladjine et al.'s (2007) form (e = 0.76 − 0.78 sin θ,
    /// e_z = 0.40/sin θ − 0.39, so shallow impacts leave steeper than they came;
    /// `passes::REBOUND_E`), otherwise it rests; either way it ejects N ≈ a v/√(gd) slow
    /// grains (a = 0.020, Kok & Renno 2009) on a flat bed, scaled on a tilted one by the energy
    /// the impactor leaves in the bed, 1 − e², at the bed's angle over that at the horizontal
    /// (`passes::impact_energy_loss`; Ho et al. 2012's energy splitting), never creating
    /// kinetic energy. The ejecta
    /// (reptons) are what makes impact ripples. The default.
    #[default]
    Literature,
}

/// What happens at the field's edges.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Edges {
    /// The field repeats: a grain that flies out of one edge comes in at the opposite one,
    /// wakes and avalanches cross the edges (the paper's demos; a tileable patch).
    #[default]
    Periodic,
    /// A patch of desert with edges: a grain that flies out is gone (counted as outflow), an
    /// upwind inflow (`inflow_flux_kg_m_s`) comes in across the edges the wind blows in
    /// through, avalanches do not cross an edge, and the bed beyond an edge is read as the
    /// edge cell's (zero-gradient). Sand stays exactly accounted:
    /// bed + airborne = initial + inflow − outflow.
    Open,
}

/// The knobs that a scene may leave at their defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdvancedParams {
    pub materials: Materials,
    pub threshold_law: ThresholdLaw,
    pub flux_law: FluxLaw,
    pub drag_law: DragLaw,
    /// σ for [`DragLaw::Linear`]; `None` = w_s/g.
    pub linear_response_time_s: Option<f64>,
    pub integrator: Integrator,
    /// Quadratic drag from a C_D·Re lookup table (true) or Cheng's formula every step (false).
    pub drag_table: bool,
    /// Height of one sand quantum (one particle) spread over a cell, m.
    pub sand_quantum_m: f64,
    /// Height z_ref whose wind sets the launch speed, m.
    pub reference_height_m: f64,
    /// Launch speed = factor × U(z_ref).
    pub launch_speed_factor: f64,
    pub launch_angle_min_deg: f64,
    pub launch_angle_max_deg: f64,
    /// Half-width of the uniform spread of launch azimuths about the wind, degrees.
    pub lateral_spread_deg: f64,
    /// Fraction of the normal velocity kept on impact (paper 2.1.3 "momentum attenuation").
    pub normal_restitution: f64,
    /// Fraction of the tangential velocity kept on impact (paper 2.1.3 "friction").
    pub tangential_restitution: f64,
    /// Velocity components below this after an impact are snapped to zero, m s⁻¹.
    pub rest_speed_m_s: f64,
    /// An energetic impact rebounds with probability max × (1 − exp(−rate × v)): 0.96 and
    /// 1 s m⁻¹, the values of Kok & Renno's (2009) COMSALT code (`load_parameters.m` of
    /// github.com/jfkok/COMSALT, "after Anderson and Haff (1991)"); otherwise it splashes
    /// (paper splash: one bed grain) or rests (literature splash).
    pub rebound_probability_max: f64,
    pub rebound_probability_rate_s_m: f64,
    /// Impact rule: the paper's one-grain splash or the literature splash with reptation.
    pub splash: SplashModel,
    /// Literature splash: mean ejecta per impact = a × v_impact / √(g d); a = 0.020 as in
    /// Kok & Renno's (2009) COMSALT code (`a_splash`, github.com/jfkok/COMSALT).
    pub ejecta_coefficient: f64,
    /// Literature splash: ejection speeds are exponential with this mean, m s⁻¹ (exponential
    /// as in COMSALT; 0.25 m/s: Rice et al. 1995 measured means of 0.24–0.30 m/s for sand
    /// impacts at 3–4 m/s; COMSALT's (1 − e)/(2.5 a) √(gd) gives ~0.27 m/s for 0.15 mm) ...
    pub ejecta_speed_mean_m_s: f64,
    /// ... cut at this maximum (the energy bound per impact uses it), m s⁻¹.
    pub ejecta_speed_max_m_s: f64,
    /// Literature splash: ejection elevation angles, uniform in [min, max], degrees.
    pub ejecta_angle_min_deg: f64,
    pub ejecta_angle_max_deg: f64,
    /// Literature splash: half-width of the ejection azimuths about the wind, degrees.
    pub ejecta_lateral_spread_deg: f64,
    /// Literature splash: half-width of the uniform out-of-plane turn of a rebound's
    /// horizontal direction, degrees (0 = rebounds keep their incoming azimuth exactly).
    pub rebound_lateral_spread_deg: f64,
    /// Gravity on the bed below the angle of repose: a grain that comes to rest rolls
    /// downslope by this many grain diameters × slope / tan(repose) (at most this many), so
    /// sand creeps down every slope in proportion to the local deposition (Nishimori & Ouchi
    /// 1993; Werner & Gillespie 1993). 0 turns it off.
    pub rest_roll_length_grains: f64,
    /// Scale of the bed orientation an impact meets (the normal its rebound and splash are
    /// reckoned against), Gaussian σ in grain diameters: the gradient of the plane fitted to
    /// the bed with Gaussian weights of this width. Splash laws are measured against the mean
    /// bed, and a cell's own slope is the shot noise of its parcels (quantum / cell size),
    /// which made the ripples' growth rates depend on the cells (docs/validation.md). The
    /// downslope roll keeps the cells' own (bilinear) slope: it is what relaxes that noise.
    /// Widths under one cell use the bilinear slope (the grid cannot resolve them).
    pub bed_slope_width_grains: f64,
    /// Morphological acceleration M (MORFAC, Roelvink 2006): every launch takes M quanta
    /// from the bed and every deposit gives M back, so the bed changes M× faster than the
    /// grains' physics (flux, feedback and splash statistics stay those of M = 1). Exactly
    /// conserving: bed + M × airborne grains is constant. A cell with fewer than M quanta
    /// cannot launch (a documented clamp). 1 = real time.
    pub morphological_acceleration: u32,
    /// Owen's feedback: the grains' drag takes momentum from the wind in height bins, so the
    /// near-bed wind weakens as transport grows and saturates it (REFERENCE deviation 5).
    pub wind_feedback: bool,
    /// Time constant over which the feedback's grain-borne stress is averaged, s.
    pub feedback_relaxation_s: f64,
    /// Side of the wind-feedback tiles, m: the feedback is resolved per tile (at most 16 per
    /// axis; bilinear between tile centres), so sheltered and open sand, and a flux growing
    /// from an open edge, each brake their own wind. 0 (the default) = one tile, the field's
    /// mean. Set it (0.25 m) on fields with open edges: with the mean field a flux growing
    /// from an open edge never saturates (docs/validation.md, "Saturation length"). Not the
    /// default yet: it weakens the lee deposit behind a tussock (docs/validation.md).
    pub feedback_tile_m: f64,
    /// Run the collapse every this many steps (1 = every step).
    pub collapse_interval_steps: u32,
    /// Collapse iterations each time it runs.
    pub collapse_iterations: u32,
    /// Number of entrainment threads; cells and pool slots are dealt out to them round-robin.
    pub entrain_groups: u32,
    /// Cap on launches from one cell in one step (matters only for huge dt or u*).
    pub max_launches_per_cell_step: u32,
    /// Monte-Carlo chains used to calibrate the launch rate against the flux law.
    pub calibration_chains: u32,
    /// Periodic (default) or open edges.
    pub edges: Edges,
    /// Open edges only: saltation flux coming in across the upwind edges, kg m⁻¹ s⁻¹ (per
    /// metre of edge across the wind; 0 = none). Each incoming grain enters at the edge as a
    /// copy of a grain in flight in the field (its velocity and height above the bed), picked
    /// in proportion to its speed across the edge (`passes::inflow_source`); the field's own
    /// saturated flux coming in then stays saturated from the edge, and any other adapts over
    /// the saturation length.
    pub inflow_flux_kg_m_s: f64,
}

impl Default for AdvancedParams {
    fn default() -> Self {
        Self {
            materials: Materials::default(),
            threshold_law: ThresholdLaw::Bagnold,
            flux_law: FluxLaw::Bagnold,
            drag_law: DragLaw::Quadratic,
            linear_response_time_s: None,
            integrator: Integrator::Exponential,
            drag_table: true,
            sand_quantum_m: 1.0e-6,
            reference_height_m: 0.01,
            launch_speed_factor: 0.25,
            launch_angle_min_deg: 30.0,
            launch_angle_max_deg: 60.0,
            lateral_spread_deg: 10.0,
            normal_restitution: 0.6,
            tangential_restitution: 0.8,
            rest_speed_m_s: 0.05,
            rebound_probability_max: 0.96,
            rebound_probability_rate_s_m: 1.0,
            splash: SplashModel::Literature,
            ejecta_coefficient: 0.02,
            ejecta_speed_mean_m_s: 0.25,
            ejecta_speed_max_m_s: 1.0,
            ejecta_angle_min_deg: 40.0,
            ejecta_angle_max_deg: 80.0,
            ejecta_lateral_spread_deg: 45.0,
            rebound_lateral_spread_deg: 10.0,
            rest_roll_length_grains: 10.0,
            bed_slope_width_grains: 10.0,
            morphological_acceleration: 1,
            wind_feedback: true,
            feedback_relaxation_s: 0.1,
            feedback_tile_m: 0.0,
            collapse_interval_steps: 10,
            collapse_iterations: 1,
            entrain_groups: 4096,
            max_launches_per_cell_step: 16,
            calibration_chains: 2048,
            edges: Edges::Periodic,
            inflow_flux_kg_m_s: 0.0,
        }
    }
}

/// Everything a sand field needs except its initial terrain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SandParams {
    pub width: u32,
    pub height: u32,
    pub cell_size_m: f64,
    pub grain_diameter_m: f64,
    pub friction_velocity_m_s: f64,
    pub wind_direction_deg: f64,
    /// `None` = bare sand, d/30.
    pub roughness_length_m: Option<f64>,
    pub repose_angle_deg: f64,
    pub dt_s: f64,
    pub max_particles: u32,
    pub seed: u64,
    pub advanced: AdvancedParams,
}

impl Default for SandParams {
    fn default() -> Self {
        Self {
            width: 128,
            height: 128,
            cell_size_m: 0.01,
            grain_diameter_m: 0.15e-3,
            friction_velocity_m_s: 0.3,
            wind_direction_deg: 0.0,
            roughness_length_m: None,
            repose_angle_deg: 33.5,
            dt_s: 0.004,
            max_particles: 65536,
            seed: 1,
            advanced: AdvancedParams::default(),
        }
    }
}

/// An invalid parameter: which field and why.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "reflect", derive(bevy_reflect::Reflect))]
pub struct ParamError {
    pub field: String,
    pub message: String,
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "invalid `{}`: {}", self.field, self.message)
    }
}

impl std::error::Error for ParamError {}

fn err(field: &str, message: impl Into<String>) -> ParamError {
    ParamError { field: field.to_string(), message: message.into() }
}

/// Checks `v` is finite and inside `[lo, hi]` (`lo_open` excludes `lo`).
fn check_range(field: &str, v: f64, lo: f64, lo_open: bool, hi: f64) -> Result<(), ParamError> {
    if !v.is_finite() {
        return Err(err(field, format!("must be a finite number, got {v}")));
    }
    let below = if lo_open { v <= lo } else { v < lo };
    if below || v > hi {
        let open = if lo_open { "(" } else { "[" };
        return Err(err(field, format!("must be in {open}{lo}, {hi}], got {v}")));
    }
    Ok(())
}

/// Largest number of cells a grid may have (buffers stay under lavapipe's 128 MiB range).
pub const MAX_CELLS: u64 = 16_777_216;
/// Largest particle pool (32 bytes each: 128 MiB).
pub const MAX_PARTICLES: u32 = 4_194_304;

impl SandParams {
    /// Validates every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.width == 0 || self.height == 0 {
            return Err(err("grid", format!("width and height must be ≥ 1, got ({}, {})", self.width, self.height)));
        }
        if self.width as u64 * self.height as u64 > MAX_CELLS {
            return Err(err("grid", format!("at most {MAX_CELLS} cells")));
        }
        check_range("cell_size_m", self.cell_size_m, 0.0, true, 1.0e3)?;
        check_range("grain_diameter_m", self.grain_diameter_m, 0.0, true, 0.01)?;
        check_range("friction_velocity_m_s", self.friction_velocity_m_s, 0.0, false, 10.0)?;
        check_range("wind_direction_deg", self.wind_direction_deg, -1.0e6, false, 1.0e6)?;
        if let Some(z0) = self.roughness_length_m {
            check_range("roughness_length_m", z0, 0.0, true, 10.0)?;
        }
        check_range("repose_angle_deg", self.repose_angle_deg, 0.0, true, 89.0)?;
        check_range("dt_s", self.dt_s, 0.0, true, 10.0)?;
        if self.max_particles > MAX_PARTICLES {
            return Err(err("max_particles", format!("at most {MAX_PARTICLES}, got {}", self.max_particles)));
        }
        let a = &self.advanced;
        let m = &a.materials;
        check_range("advanced.materials.grain_density_kg_m3", m.grain_density_kg_m3, 0.0, true, 1.0e5)?;
        check_range("advanced.materials.air_density_kg_m3", m.air_density_kg_m3, 0.0, true, 1.0e3)?;
        check_range("advanced.materials.air_kinematic_viscosity_m2_s", m.air_kinematic_viscosity_m2_s, 0.0, true, 1.0)?;
        check_range("advanced.materials.bed_porosity", m.bed_porosity, 0.0, false, 0.99)?;
        if let Some(s) = a.linear_response_time_s {
            check_range("advanced.linear_response_time_s", s, 0.0, true, 1.0e3)?;
        }
        check_range("advanced.sand_quantum_m", a.sand_quantum_m, 0.0, true, 1.0)?;
        check_range("advanced.reference_height_m", a.reference_height_m, 0.0, false, 100.0)?;
        check_range("advanced.launch_speed_factor", a.launch_speed_factor, 0.0, false, 10.0)?;
        check_range("advanced.launch_angle_min_deg", a.launch_angle_min_deg, 0.0, false, 90.0)?;
        check_range("advanced.launch_angle_max_deg", a.launch_angle_max_deg, a.launch_angle_min_deg, false, 90.0)?;
        check_range("advanced.lateral_spread_deg", a.lateral_spread_deg, 0.0, false, 180.0)?;
        check_range("advanced.normal_restitution", a.normal_restitution, 0.0, false, 1.0)?;
        check_range("advanced.tangential_restitution", a.tangential_restitution, 0.0, false, 1.0)?;
        check_range("advanced.rest_speed_m_s", a.rest_speed_m_s, 0.0, true, 100.0)?;
        check_range("advanced.rebound_probability_max", a.rebound_probability_max, 0.0, false, 1.0)?;
        check_range("advanced.rebound_probability_rate_s_m", a.rebound_probability_rate_s_m, 0.0, false, 1.0e3)?;
        check_range("advanced.ejecta_coefficient", a.ejecta_coefficient, 0.0, false, 1.0)?;
        check_range("advanced.ejecta_speed_mean_m_s", a.ejecta_speed_mean_m_s, 0.0, true, 100.0)?;
        check_range("advanced.ejecta_speed_max_m_s", a.ejecta_speed_max_m_s, a.ejecta_speed_mean_m_s, true, 100.0)?;
        check_range("advanced.ejecta_angle_min_deg", a.ejecta_angle_min_deg, 0.0, false, 90.0)?;
        check_range("advanced.ejecta_angle_max_deg", a.ejecta_angle_max_deg, a.ejecta_angle_min_deg, false, 90.0)?;
        check_range("advanced.ejecta_lateral_spread_deg", a.ejecta_lateral_spread_deg, 0.0, false, 180.0)?;
        check_range("advanced.rebound_lateral_spread_deg", a.rebound_lateral_spread_deg, 0.0, false, 180.0)?;
        check_range("advanced.rest_roll_length_grains", a.rest_roll_length_grains, 0.0, false, 1.0e4)?;
        check_range("advanced.bed_slope_width_grains", a.bed_slope_width_grains, 0.0, false, 1.0e4)?;
        check_range("advanced.feedback_relaxation_s", a.feedback_relaxation_s, 0.0, true, 1.0e3)?;
        check_range("advanced.feedback_tile_m", a.feedback_tile_m, 0.0, false, 1.0e6)?;
        if a.morphological_acceleration == 0 || a.morphological_acceleration > 1000 {
            return Err(err("advanced.morphological_acceleration", format!("must be in [1, 1000], got {}", a.morphological_acceleration)));
        }
        check_range("advanced.inflow_flux_kg_m_s", a.inflow_flux_kg_m_s, 0.0, false, 10.0)?;
        if a.inflow_flux_kg_m_s > 0.0 && a.edges == Edges::Periodic {
            return Err(err("advanced.inflow_flux_kg_m_s", "an inflow needs `edges: Open` (a periodic field has no upwind edge)"));
        }
        if a.collapse_interval_steps == 0 {
            return Err(err("advanced.collapse_interval_steps", "must be ≥ 1"));
        }
        if a.entrain_groups == 0 {
            return Err(err("advanced.entrain_groups", "must be ≥ 1"));
        }
        if a.max_launches_per_cell_step == 0 {
            return Err(err("advanced.max_launches_per_cell_step", "must be ≥ 1"));
        }
        Ok(())
    }

    pub fn cell_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The roughness length actually used: the given one or d/30.
    pub fn z0(&self) -> f64 {
        self.roughness_length_m.unwrap_or_else(|| physics::bare_sand_roughness(self.grain_diameter_m))
    }

    /// Fluid threshold u*t of the selected law.
    pub fn threshold(&self) -> f64 {
        physics::threshold_friction_velocity(self.advanced.threshold_law, self.grain_diameter_m, &self.advanced.materials)
    }

    /// Whether any cell can entrain (u* > u*t). With no plants the wind is uniform.
    pub fn above_threshold(&self) -> bool {
        self.friction_velocity_m_s > self.threshold()
    }

    /// Mass of one sand quantum, kg.
    pub fn quantum_mass_kg(&self) -> f64 {
        self.advanced.materials.bulk_density() * self.cell_size_m * self.cell_size_m * self.advanced.sand_quantum_m
    }

    /// Launch speed v0 = factor × U(z_ref), m s⁻¹.
    pub fn launch_speed(&self) -> f64 {
        self.advanced.launch_speed_factor
            * physics::log_wind(self.friction_velocity_m_s, self.z0(), self.advanced.reference_height_m)
    }

    /// Largest height difference (in quanta) allowed between axis and diagonal neighbours.
    pub fn allowed_step_quanta(&self) -> (i32, i32) {
        let t = self.repose_angle_deg.to_radians().tan();
        let q = self.advanced.sand_quantum_m;
        let clamp = |v: f64| v.floor().clamp(0.0, (1u32 << 30) as f64) as i32;
        (clamp(t * self.cell_size_m / q), clamp(t * std::f64::consts::SQRT_2 * self.cell_size_m / q))
    }

    /// Incoming grains per step across the upwind edges (open edges): inflow flux × the
    /// edge length the wind crosses (Ly |cos θ| + Lx |sin θ|) × dt / grain mass.
    pub fn inflow_grains_per_step(&self) -> f64 {
        if self.advanced.edges != Edges::Open || self.advanced.inflow_flux_kg_m_s <= 0.0 {
            return 0.0;
        }
        let dir = self.wind_direction_deg.to_radians();
        let (lx, ly) = (self.width as f64 * self.cell_size_m, self.height as f64 * self.cell_size_m);
        let across = ly * dir.cos().abs() + lx * dir.sin().abs();
        self.advanced.inflow_flux_kg_m_s * across * self.dt_s / self.quantum_mass_kg()
    }

    /// Wind-feedback tiles along x and y: ⌈side / feedback_tile_m⌉, 1 to 16 (1 × 1 with the
    /// feedback off or `feedback_tile_m` = 0).
    pub fn feedback_tiles(&self) -> (u32, u32) {
        let a = &self.advanced;
        if !a.wind_feedback || !(a.feedback_tile_m > 0.0) {
            return (1, 1);
        }
        let n = |cells: u32| ((cells as f64 * self.cell_size_m / a.feedback_tile_m).ceil() as u32).clamp(1, crate::feedback::MAX_TILES_PER_AXIS);
        (n(self.width), n(self.height))
    }

    /// Effective number of entrainment groups: never more than cells or pool slots.
    pub fn group_count(&self) -> u32 {
        let n = self.cell_count() as u64;
        (self.advanced.entrain_groups as u64).min(n).min(self.max_particles.max(1) as u64).max(1) as u32
    }
}
