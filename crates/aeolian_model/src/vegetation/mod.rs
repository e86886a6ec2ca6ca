//! Plants and the wind field they make (paper 2.2–2.3, corrected per REFERENCE items 5–7).
//!
//! The field is baked whenever plants or wind change ([`bake`], [`WindBaker`]; its GPU twin,
//! `bevy_aeolian::wind_bake`, takes [`GpuBakeInputs`]),
//! into per-cell values both backends read: a wind-speed factor (Schlichting far wakes with
//! Okin's near-ground recovery, combined multiplicatively so the wind never reverses, times
//! the wind a cover leaves the sand: Raupach's drag partition), the sand's roughness
//! length, the launch-rate ratio of open sand at the local shear, trunk cells, and a cell → plant map
//! for grain–plant collisions. The bake runs only on change, a moved plant re-bakes only its own
//! wake (exactly), and its result is identical on both backends; see `docs/benchmarks.md`
//! for its cost.

mod bake;
mod gpu_inputs;

pub use bake::{plant_set_changes, BakeStats, WindBaker, MAX_LOG_TERM};
pub use gpu_inputs::{cover_bins, GpuBakeGrid, GpuBakeInputs, GpuBakePlant, COVER_BIN_NODES};

use crate::params::{Edges, ParamError, SandParams};
use crate::physics;
use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

/// What a plant does to grains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "reflect", derive(bevy_reflect::Reflect))]
pub enum PlantKind {
    /// A solid cylinder (bole, cactus): grains bounce off it; its cells never erode or fill.
    Trunk,
    /// A porous canopy (grass tussock, shrub): grains inside may be trapped.
    #[default]
    Porous,
}

/// One plant, in field coordinates (x, y in metres from the corner of cell (0, 0)).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSpec {
    pub kind: PlantKind,
    pub position_m: (f64, f64),
    pub height_m: f64,
    /// Diameter of the cylinder that stands for the plant.
    pub breadth_m: f64,
    /// Optical porosity β in [0, 1].
    pub porosity: f64,
    /// Drag coefficient; `None` = Guan et al. (2003), 1.08 (1 − β^1.8).
    #[serde(default)]
    pub drag_coefficient: Option<f64>,
}

/// Guan, Zhang & Zhu (2003): C_d = 1.08 (1 − β^1.8).
pub fn guan_drag_coefficient(porosity: f64) -> f64 {
    1.08 * (1.0 - porosity.clamp(0.0, 1.0).powf(1.8))
}

/// Schlichting's mixing-length constant β (REFERENCE item 7).
pub const WAKE_BETA: f64 = 0.18;
/// The wake deficit is capped smoothly at this fraction of U∞ (tanh), so one plant never
/// stops the wind and the near wake, where the far-wake formula diverges, stays finite.
pub const WAKE_MAX_DEFICIT: f64 = 0.9;
/// Wakes fade out (smoothstep) between 0.8 and 1.0 of this many plant heights downwind. With
/// the near-ground recovery ([`LEE_RECOVERY_HEIGHTS`]) the deficit left at 16 h is at most
/// 0.9 e^{−16/4.8} = 3 % of the wind (2 % behind the demo tussocks), so the fade changes the
/// field by less than that, over 4 plant heights.
pub const WAKE_LENGTH_HEIGHTS: f64 = 20.0;
/// Near the ground a plant's wake is re-energised by the boundary layer above it, so the lee
/// shear recovers exponentially with distance: Okin (2008), u*s/u* = U + (1 − U)(1 − e^{−x/(c h)}),
/// c ≈ 4.8 (REFERENCE item 10; a public implementation uses 5.2). The field takes Okin's form
/// on the wake's centre line, with the near-lee deficit 1 − U set by the plant's drag
/// ([`near_lee_deficit`]), and Schlichting's lateral shape across it. Until 2026-12-24 it
/// multiplied Schlichting's x^{−1/2} decay by Okin's exponential, which recovers faster than
/// either: 90 % at 6 h, where either of REFERENCE's parameter sets gives 9–12 h.
pub const LEE_RECOVERY_HEIGHTS: f64 = 4.8;
/// Radius (in mean plant heights) of the disc whose area the local frontal-area index λ is
/// averaged over. The window itself is a biweight (1 − r²/R²)² of radius √3 × this, which has
/// the same area (πR²/3) and weighs a plant at the centre the same as the disc did, but fades
/// to zero with zero slope at its edge — so λ and the cover's wind factor change smoothly
/// instead of stepping at a disc edge.
pub const ROUGHNESS_WINDOW_HEIGHTS: f64 = 10.0;
/// Below this λ the cover is a few isolated plants, which act through their wakes alone:
/// Raupach's drag partition ([`cover_wind_factor`]) is not applied (otherwise a lone tussock
/// would lower the wind over a 10 h disc and double-count its own wake). It comes in by a
/// smoothstep of (λ − λ_min)/λ_min (full at 2 λ_min). Why there: plants act as one rough
/// surface once their wakes interfere (Morris 1955's isolated → wake-interference regimes),
/// i.e. once their spacing S falls below the lee recovery length; Okin's recovery (c = 4.8)
/// reaches 90 % at c h ln 10 = 11 h, and λ = b h / S² puts S = 11 h at λ = 0.0066 for the
/// demos' tussocks (b/h = 0.8), inside the blend (S = 12.6 h → 8.9 h). The bake's own wakes
/// recover to 90 % at 8–10 h (their near-lee U is above Okin's U = 0 of that estimate), so the
/// blend counts a cover about where their wakes start to overlap.
pub const COVER_LAMBDA_MIN: f64 = 0.005;

/// Biweight window weight at distance `dist` of a window of radius `radius`.
pub fn window_weight(dist: f64, radius: f64) -> f64 {
    if dist >= radius {
        return 0.0;
    }
    let t = 1.0 - (dist / radius) * (dist / radius);
    t * t
}

/// How much of λ acts as a cover (for Raupach's drag partition): none below
/// λ_min (isolated plants act through their wakes; counting their drag again as a cover
/// would double count it), all of it above 2 λ_min, a smoothstep between.
pub fn cover_weight(lambda: f64) -> f64 {
    let t = ((lambda - COVER_LAMBDA_MIN) / COVER_LAMBDA_MIN).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The partition is applied up to this λ: Raupach, Gillette & Leys (1993) verified it on
/// sparse covers, and Lettau's sparse-array description, which λ comes from, holds to
/// λ ≈ 0.1 (REFERENCE item 5).
pub const COVER_LAMBDA_MAX: f64 = 0.1;

impl PlantSpec {
    /// Checks the plant; the field is named `plants[index].field`.
    pub fn validate(&self, index: usize) -> Result<(), ParamError> {
        let e = |f: &str, m: String| Err(ParamError { field: format!("plants[{index}].{f}"), message: m });
        let (x, y) = self.position_m;
        if !(x.is_finite() && y.is_finite()) {
            return e("position_m", format!("must be finite, got ({x}, {y})"));
        }
        if !(self.height_m.is_finite() && self.height_m >= 0.0) {
            return e("height_m", format!("must be a finite number ≥ 0, got {}", self.height_m));
        }
        if !(self.breadth_m.is_finite() && self.breadth_m >= 0.0) {
            return e("breadth_m", format!("must be a finite number ≥ 0, got {}", self.breadth_m));
        }
        if !(self.porosity.is_finite() && (0.0..=1.0).contains(&self.porosity)) {
            return e("porosity", format!("must be in [0, 1], got {}", self.porosity));
        }
        if let Some(cd) = self.drag_coefficient {
            if !(cd.is_finite() && (0.0..=5.0).contains(&cd)) {
                return e("drag_coefficient", format!("must be in [0, 5], got {cd}"));
            }
        }
        Ok(())
    }

    pub fn drag(&self) -> f64 {
        self.drag_coefficient.unwrap_or_else(|| guan_drag_coefficient(self.porosity))
    }

    /// The frontal area the cover's drag partition counts for this plant (m²): b h × C_d / C_d(β
    /// = 0), a solid element of the same drag. Raupach's β = C_R/C_S is the element's drag
    /// coefficient over the surface's (Raupach 1992), so a porous plant's share of it scales
    /// with its own C_d (Guan et al. 2003 at β = 0: 1.08), and β → 1 leaves no cover: a fully
    /// porous plant is no plant (REFERENCE item 10's check).
    pub fn partition_area_m2(&self) -> f64 {
        self.breadth_m * self.height_m * self.drag().max(0.0) / guan_drag_coefficient(0.0)
    }

    /// A plant of zero height or breadth has no effect (documented, not an error).
    pub fn is_inert(&self) -> bool {
        self.height_m <= 0.0 || self.breadth_m <= 0.0
    }
}

/// Velocity deficit (U∞ − U)/U∞ of Schlichting's plane far wake at `x` downwind and `y`
/// across, for drag coefficient `cd` and diameter `d`: (√10/(18β)) √(cd d/x) [1 − (|y|/b)^{3/2}]²,
/// b = √10 β √(x cd d); zero upwind and outside |y| < b. Uncapped.
pub fn schlichting_deficit(cd: f64, d: f64, x: f64, y: f64) -> f64 {
    let across = schlichting_profile(cd, d, x, y);
    if across == 0.0 {
        return 0.0;
    }
    10f64.sqrt() / (18.0 * WAKE_BETA) * (cd * d / x).sqrt() * across
}

/// The lateral shape of Schlichting's far wake, [1 − (|y|/b)^{3/2}]² with half-width
/// b = √10 β √(x cd d): 1 on the centre line, 0 upwind and outside |y| < b.
fn schlichting_profile(cd: f64, d: f64, x: f64, y: f64) -> f64 {
    if !(x > 0.0) || cd <= 0.0 || d <= 0.0 {
        return 0.0;
    }
    let b = 10f64.sqrt() * WAKE_BETA * (x * cd * d).sqrt();
    let eta = y.abs() / b;
    if eta >= 1.0 {
        return 0.0;
    }
    (1.0 - eta.powf(1.5)).powi(2)
}

/// Schlichting's deficit smoothly capped at [`WAKE_MAX_DEFICIT`] (a free wake: no recovery).
pub fn capped_schlichting_deficit(cd: f64, d: f64, x: f64, y: f64) -> f64 {
    WAKE_MAX_DEFICIT * (schlichting_deficit(cd, d, x, y) / WAKE_MAX_DEFICIT).tanh()
}

/// The near-lee deficit 1 − U of Okin's lee recovery for a plant of drag coefficient `cd`,
/// breadth `d` and height `h`: Schlichting's capped centre-line deficit one plant height
/// downwind, where the far-wake form begins to hold behind a bluff body (closer in it
/// diverges and only the cap speaks). So a denser or broader plant shelters more (U = 0.38
/// for the trunk scene's tussock, REFERENCE's U ≈ 0.32 from memory) and β → 1 (C_D → 0) none.
pub fn near_lee_deficit(cd: f64, d: f64, h: f64) -> f64 {
    capped_schlichting_deficit(cd, d, h, 0.0)
}

/// The deficit the field uses behind a plant of height `h` whose near-lee deficit is
/// `near_lee` ([`near_lee_deficit`], a constant of the plant that the bake keeps with it):
/// Okin's lee recovery on the centre line, `near_lee` × e^{−x/(c h)}
/// ([`LEE_RECOVERY_HEIGHTS`]), across it Schlichting's profile [1 − (|y|/b)^{3/2}]² of
/// half-width b = √10 β √(x cd d), faded out at the wake's end (`length` m downwind).
pub fn wake_deficit(near_lee: f64, cd: f64, d: f64, h: f64, x: f64, y: f64, length: f64) -> f64 {
    if x >= length || !(h > 0.0) {
        return 0.0;
    }
    let across = schlichting_profile(cd, d, x, y);
    if across == 0.0 {
        return 0.0;
    }
    let t = ((x / length - 0.8) / 0.2).clamp(0.0, 1.0);
    let fade = 1.0 - t * t * (3.0 - 2.0 * t);
    near_lee * across * (-x / (LEE_RECOVERY_HEIGHTS * h)).exp() * fade
}

/// How far a trunk's near field reaches, in trunk radii: the speed-up of
/// [`trunk_near_field_log`] is tapered from its full value at [`TRUNK_NEAR_FULL_RADII`] to
/// none here (potential flow's (R/r)² is 6 % at 4 R), so the wind factor has no step.
pub const TRUNK_NEAR_RADII: f64 = 4.0;
/// Radii within which a trunk's near field is potential flow's, untapered.
pub const TRUNK_NEAR_FULL_RADII: f64 = 2.5;
/// The largest wind factor a cell may have: the speed-up beside a trunk is at most 2 (potential
/// flow at the stem's side; two trunks' near fields multiply, and the product is capped here).
pub const MAX_WIND_FACTOR: f64 = 2.0;

/// The bound on the baked wind factor of a field with the plants `live` (the kernels' plants):
/// [`MAX_WIND_FACTOR`] where a trunk's near field can speed the wind up, else 1 (wakes and
/// cover only slow it).
pub fn max_cell_factor(live: &[GpuPlant]) -> f32 {
    if live.iter().any(|p| p.kind == 0) { MAX_WIND_FACTOR as f32 } else { 1.0 }
}

/// −ln of the near-bed wind speed-up beside a solid trunk of radius `radius`, at a cell
/// `r` m from its axis (`along`, `across` the wind): the contraction of the streamlines
/// around a circular cylinder, by potential flow |u|²/U² = 1 − 2 (R/r)² cos 2θ + (R/r)⁴ (θ
/// from the wind direction; 2 U at the stem's sides, so 4× the bed shear there), where it
/// speeds the wind up (the flanks and sides); 0 in front of and behind the stem, where
/// potential flow would slow it: behind, the wake takes over ([`wake_deficit`]), and in
/// front, near the bed, the horseshoe vortex's downflow raises the bed shear instead of the
/// stagnation lowering it (the three mechanisms of scour at a pile: horseshoe vortex,
/// contraction of the streamlines at the sides, vortex shedding behind — Sumer & Fredsøe,
/// "Scour around pile in combined waves and current", J. Hydraul. Eng.; the bed shear at a
/// pier on a still flat bed starts at ~4 times the approach flow's, which the contraction's
/// 2² matches: docs/validation.md, "Scour beside a trunk"). Tapered to 0 between
/// [`TRUNK_NEAR_FULL_RADII`] and [`TRUNK_NEAR_RADII`] radii; 0 inside the stem. The vortex
/// itself is not modelled (docs/validation.md, "Scour beside a trunk").
pub fn trunk_near_field_log(r: f64, along: f64, across: f64, radius: f64) -> f64 {
    if !(radius > 0.0) || !(r > radius) || r >= TRUNK_NEAR_RADII * radius {
        return 0.0;
    }
    let a = (radius / r).powi(2);
    let cos_2theta = (along * along - across * across) / (r * r);
    let u2 = 1.0 - 2.0 * a * cos_2theta + a * a;
    if !(u2 > 1.0) {
        return 0.0;
    }
    let t = ((r / radius - TRUNK_NEAR_FULL_RADII) / (TRUNK_NEAR_RADII - TRUNK_NEAR_FULL_RADII)).clamp(0.0, 1.0);
    let taper = 1.0 - t * t * (3.0 - 2.0 * t);
    -0.5 * u2.ln() * taper
}

/// Cell flags.
pub const CELL_TRUNK: u32 = 1;

/// A plant as the kernels see it (32 bytes; WGSL `Plant`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuPlant {
    pub x: f32,
    pub y: f32,
    pub radius: f32,
    pub height: f32,
    /// Trapping rate inside a porous canopy per metre of path: (1 − β)/breadth.
    pub trap_per_m: f32,
    /// 0 trunk, 1 porous.
    pub kind: u32,
    pub _pad: [u32; 2],
}

/// The baked field. With no (effective) plants it is `None` in the simulation: the kernels
/// then read none of it and a run is bit-identical to one without vegetation.
#[derive(Clone, Debug, PartialEq)]
pub struct WindField {
    /// Per cell: [wind-speed factor U/U∞, roughness length z0 (m), launch-rate ratio, flags].
    pub cells: Vec<[f32; 4]>,
    /// Per cell: index into `plants` of the plant whose footprint covers it, or −1.
    pub plant_of_cell: Vec<i32>,
    pub plants: Vec<GpuPlant>,
}

impl WindField {
    /// Whether cell `i` lies inside a trunk (no erosion, no collapse in or out).
    pub fn is_trunk(&self, i: usize) -> bool {
        self.cells[i][3].to_bits() & CELL_TRUNK != 0
    }

    /// Whether any cell can launch grains aerodynamically: its launch-rate ratio is above 0
    /// (the local shear exceeds the threshold the cover leaves it). Under a cover that shuts
    /// every cell (Demo 4), only ejecta and inflow can start grains, so entrainment need not
    /// walk the cells (`passes::entrain`; the GPU twin is `sand.wgsl`'s `S_LAUNCHABLE`, which
    /// lets the plugin's field run idle).
    pub fn can_launch(&self) -> bool {
        self.cells.iter().any(|c| c[2] > 0.0)
    }
}

/// Minimal-image offset on a periodic axis of length `len`.
fn min_image(d: f64, len: f64) -> f64 {
    d - (d / len).round() * len
}

/// The wind factor R_t a cover of frontal-area index `lambda` leaves the sand between its
/// plants: they take all but R_t² = 1/[(1 − mσλ)(1 + mβλ)] of the wind's stress (Raupach,
/// Gillette & Leys 1993), for the cover part of λ ([`cover_weight`]; isolated plants act
/// through their wakes alone). The bake multiplies the wind factor by R_t, so everything that reads the near-bed wind —
/// the launch threshold (exceeded exactly where R93's raised threshold u*t/R_t is), the grains'
/// flight and Owen's feedback, whose grains can then draw only that share from the air — sees
/// the partition. Raising only the launch threshold (as before) left the splash cascade,
/// which the threshold does not gate, carrying bare sand's flux over a cover.
pub fn cover_wind_factor(lambda: f64) -> f64 {
    1.0 / threshold_multiplier((cover_weight(lambda) * lambda).min(COVER_LAMBDA_MAX))
}

/// Drag-partition threshold multiplier 1/R_t = [(1 − mσλ)(1 + mβλ)]^{1/2} (Raupach, Gillette &
/// Leys 1993; m = 0.5, σ = 1, β = 90).
pub fn threshold_multiplier(lambda: f64) -> f64 {
    let (m, sigma, beta) = (0.5, 1.0, 90.0);
    ((1.0 - m * sigma * lambda).max(1e-3) * (1.0 + m * beta * lambda)).sqrt()
}

/// Bagnold's law (the paper's) has no threshold term: its launch rate does not fall to 0 at
/// the threshold, and a cut there stepped the local launch ratio from a finite value to 0
/// along the wake contour where the wind factor crosses u*t/u* (the Demo 3 renders showed
/// that contour as a line in the bed). Where nothing else thins launches near the threshold
/// (the calibrated mode: no wind feedback) the ratio is tapered with Owen's threshold
/// factor 1 − u*t²/u*² (REFERENCE item 2), normalised at the open field's u*: open sand
/// keeps ratio 1 and the ratio falls continuously to 0 at the threshold `ut`. The other
/// laws vanish continuously there (factor 1); with the feedback, the excess bed stress of
/// each cell thins its launches ([`crate::feedback::FeedbackState::cell_launch_share`]).
pub fn threshold_taper(law: physics::FluxLaw, u_loc: f64, u_open: f64, ut: f64) -> f64 {
    if law != physics::FluxLaw::Bagnold || !(u_loc > ut) || !(u_open > ut) {
        return 1.0;
    }
    (1.0 - (ut / u_loc).powi(2)) / (1.0 - (ut / u_open).powi(2))
}

/// Nodes of a [`LaunchRatioTable`]: u*t + (u* − u*t) j / 16, j = 0 … 16.
pub const LAUNCH_RATIO_NODES: usize = 17;

/// Shears at which a [`LaunchRatioTable`] calibrates the launch rate: u*t + (u* − u*t) j / 8,
/// j = 1 … 8.
const FIT_NODES: usize = 8;

/// A sheltered cell's aerodynamic launch rate as a share of the open field's: rate(u)/rate(u*)
/// at the local shear u, where rate(u) = q(u)/(m L(u)) is the launch rate that open sand
/// at u* = u is calibrated to ([`crate::sim::calibrate`]: the flux law over the mean
/// transport length of a launch). So a cover that leaves the sand the shear u*R_t launches
/// what bare sand at u*R_t launches, on any bed. (The ratio used to be the flux law's
/// q(u)/q(u*), which assumes L does not change with u: on a 4 mm rough bed, where
/// launches carry the transport, a cover then moved 0.48 of bare sand's flux at u*R_t, and
/// 0.71 in the calibrated mode on a grain bed: test `a_cover_takes_its_share_of_the_stress_from_the_flux`.)
///
/// The rate is calibrated at 8 shears above the threshold, each with an eighth of the
/// scene's calibration chains (the same chains at every shear, so their noise is shared;
/// together one calibration's cost), and a least-squares cubic in u through them takes out
/// the rest of the Monte-Carlo noise (a noisy node's kink would show as a line along the
/// wake contour where u crosses it); the table holds the cubic over its value at u*, at
/// the 17 nodes, clamped to [0, 1] (a rate above the open field's — the literature mode's
/// own-hop transport length gives one just above the threshold on a grain bed — cannot be
/// drawn by thinning the open field's launches), and is read linearly between nodes, 0 at
/// and below the threshold. Bagnold's law is tapered on top of it in the calibrated mode
/// ([`threshold_taper`]). A table is computed once per set of parameters in a process and
/// kept ([`LaunchRatioTable::of`]).
#[derive(Clone, Debug, PartialEq)]
pub struct LaunchRatioTable {
    /// The open field's fluid threshold u*t (node 0), m s⁻¹.
    pub u_t: f64,
    /// The open field's u* (node 16), m s⁻¹.
    pub u_star: f64,
    /// Node spacing in u, m s⁻¹ (0 when the open field is at or below the threshold).
    pub du: f64,
    /// The ratio at each node (before the taper); node 16 is 1 unless nothing launches.
    pub ratio: [f64; LAUNCH_RATIO_NODES],
    /// Whether Bagnold's law is tapered ([`threshold_taper`]: the calibrated mode).
    pub taper: bool,
}

impl LaunchRatioTable {
    /// Calibrates the table of `p` (the cost of one calibration; [`Self::of`] keeps it).
    pub fn new(p: &SandParams) -> Self {
        use rayon::prelude::*;
        let (ut, u) = (p.threshold(), p.friction_velocity_m_s);
        let taper = !p.advanced.wind_feedback && p.advanced.flux_law == physics::FluxLaw::Bagnold;
        let mut ratio = [0.0; LAUNCH_RATIO_NODES];
        let last = LAUNCH_RATIO_NODES - 1;
        if !(u > ut) {
            return Self { u_t: ut, u_star: u, du: 0.0, ratio, taper };
        }
        let du = (u - ut) / last as f64;
        let chains = (p.advanced.calibration_chains / 8).max(64);
        let rates: Vec<f64> = (1..=FIT_NODES).into_par_iter().map(|j| crate::sim::launch_rate_at(p, if j == FIT_NODES { u } else { ut + (u - ut) * j as f64 / FIT_NODES as f64 }, chains)).collect();
        if let Some(c) = cubic_fit(&rates) {
            let fit = |x: f64| c[0] + x * (c[1] + x * (c[2] + x * c[3]));
            let top = fit(1.0);
            if top > 0.0 && top.is_finite() {
                for (j, r) in ratio.iter_mut().enumerate() {
                    *r = if j == last { 1.0 } else { (fit(j as f64 / last as f64) / top).clamp(0.0, 1.0) };
                }
            }
        }
        Self { u_t: ut, u_star: u, du, ratio, taper }
    }

    /// The table of `p`, calibrated on first use in this process and kept (the last few).
    pub fn of(p: &SandParams) -> std::sync::Arc<Self> {
        use std::sync::{Arc, Mutex};
        static KEPT: Mutex<Vec<(SandParams, Arc<LaunchRatioTable>)>> = Mutex::new(Vec::new());
        if let Some(t) = KEPT.lock().ok().and_then(|k| k.iter().find(|(q, _)| q == p).map(|(_, t)| t.clone())) {
            return t;
        }
        let t = Arc::new(Self::new(p));
        if let Ok(mut k) = KEPT.lock() {
            if k.len() >= 8 {
                k.remove(0);
            }
            k.push((p.clone(), t.clone()));
        }
        t
    }

    /// The ratio at local shear `u` (linear between nodes, tapered where [`Self::taper`]; 0
    /// at or below the threshold, at most 1).
    pub fn at(&self, u: f64) -> f64 {
        if !(u > self.u_t) || !(self.du > 0.0) {
            return 0.0;
        }
        let last = LAUNCH_RATIO_NODES - 1;
        let f = ((u - self.u_t) / self.du).min(last as f64);
        let i = (f.floor() as usize).min(last - 1);
        let t = f - i as f64;
        let r = self.ratio[i] + t * (self.ratio[i + 1] - self.ratio[i]);
        if self.taper { (r * threshold_taper(physics::FluxLaw::Bagnold, u, self.u_star, self.u_t)).min(1.0) } else { r }
    }
}

/// Least-squares cubic c0 + c1 x + c2 x² + c3 x³ through `y[j]` at x = (j + 1)/n (the
/// shears above the threshold, x = 1 at u*); `None` if the system is singular or a value is
/// not finite.
fn cubic_fit(y: &[f64]) -> Option<[f64; 4]> {
    let n = y.len() as f64;
    let (mut a, mut b) = ([[0.0f64; 4]; 4], [0.0f64; 4]);
    for (j, &v) in y.iter().enumerate() {
        if !v.is_finite() {
            return None;
        }
        let x = (j + 1) as f64 / n;
        let pw = [1.0, x, x * x, x * x * x];
        for r in 0..4 {
            b[r] += pw[r] * v;
            for c in 0..4 {
                a[r][c] += pw[r] * pw[c];
            }
        }
    }
    // Gaussian elimination with partial pivoting.
    for col in 0..4 {
        let piv = (col..4).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if !(a[piv][col].abs() > 1e-12) {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..4 {
            let f = a[r][col] / a[col][col];
            for c in col..4 {
                a[r][c] -= f * a[col][c];
            }
            b[r] -= f * b[col];
        }
    }
    let mut c = [0.0f64; 4];
    for r in (0..4).rev() {
        c[r] = (b[r] - (r + 1..4).map(|k| a[r][k] * c[k]).sum::<f64>()) / a[r][r];
    }
    c.iter().all(|v| v.is_finite()).then_some(c)
}

/// The benchmarks' cover (`bench_vegetation`, `bench_gpu`): `n` plants of 10 cm × 8 cm,
/// β = 0.5, every fourth a trunk, at hashed places over an `lx` × `ly` m field.
pub fn benchmark_cover(n: usize, lx: f64, ly: f64) -> Vec<PlantSpec> {
    (0..n)
        .map(|i| {
            let h = crate::rng::hash4(11, i as u32, 0, 0);
            PlantSpec {
                kind: if i % 4 == 0 { PlantKind::Trunk } else { PlantKind::Porous },
                position_m: ((h % 2560) as f64 / 2560.0 * lx, ((h >> 12) % 2560) as f64 / 2560.0 * ly),
                height_m: 0.1,
                breadth_m: 0.08,
                porosity: 0.5,
                drag_coefficient: None,
            }
        })
        .collect()
}

/// Bakes the field for `plants` over the grid of `p`. Plants must be valid
/// ([`PlantSpec::validate`]); inert plants are skipped. Returns `None` if no plant is left.
/// A fresh [`WindBaker`]; keep one to re-bake a few moved plants cheaply.
pub fn bake(p: &SandParams, plants: &[PlantSpec]) -> Option<WindField> {
    WindBaker::default().bake(p, plants).0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guan_table() {
        for (b, cd) in [(0.0, 1.08), (0.2, 1.02), (0.3, 0.96), (0.5, 0.77), (0.61, 0.64), (0.8, 0.36)] {
            let g = guan_drag_coefficient(b);
            assert!((g - cd).abs() / cd < 0.01, "β={b}: {g} vs {cd}");
        }
    }

    /// REFERENCE item 7: ∫(U∞ − U)dy / (U∞ C_D d) = 0.5, centre-line 0.976 √(C_D d/x), zero at |y| ≥ b.
    #[test]
    fn wake_momentum_deficit_is_half_cd_d() {
        let (cd, d) = (0.77f64, 0.3f64);
        for xm in [50.0f64, 200.0, 1000.0] {
            let x = xm * cd * d;
            let b = 10f64.sqrt() * WAKE_BETA * (x * cd * d).sqrt();
            let n = 20_000;
            let (mut raw, mut used) = (0.0, 0.0);
            for i in 0..n {
                let y = -1.2 * b + 2.4 * b * (i as f64 + 0.5) / n as f64;
                raw += schlichting_deficit(cd, d, x, y) * 2.4 * b / n as f64;
                used += capped_schlichting_deficit(cd, d, x, y) * 2.4 * b / n as f64;
            }
            assert!((raw / (cd * d) - 0.5).abs() < 0.005, "x={xm} CdD: {}", raw / (cd * d));
            assert!((used / (cd * d) - 0.5).abs() < 0.05, "capped x={xm} CdD: {}", used / (cd * d));
            let centre = schlichting_deficit(cd, d, x, 0.0);
            assert!((centre / (cd * d / x).sqrt() - 0.976).abs() < 0.01);
            assert_eq!(schlichting_deficit(cd, d, x, b), 0.0);
            assert_eq!(schlichting_deficit(cd, d, -x, 0.0), 0.0);
        }
    }

    /// REFERENCE item 10's test idea: behind a porous tussock (h = w = 0.3 m, β = 0.5) the lee
    /// shear (∝ the baked wind factor) recovers to 90 % of the upwind value within 5–15 plant
    /// heights, and within the 9–12 h that Okin's form gives with either of REFERENCE's
    /// parameter sets — in any wind direction and cell size; for other plants the recovery is
    /// monotonic and done (90 %) by 15 h. Before the near-ground recovery the trunk scene's
    /// tussock was still at 0.83 at 20 h (90 % only where the fade cut the wake, 24–30 h).
    #[test]
    fn lee_wind_recovers_within_5_to_15_plant_heights() {
        let centre_line = |h: f64, w: f64, beta: f64, dir: f64, per_h: f64| -> Vec<(f64, f64)> {
            let dx = h / per_h;
            let n = (2.0 * 24.0 * per_h) as u32;
            let mut p = SandParams { width: n, height: n, cell_size_m: dx, wind_direction_deg: dir, ..Default::default() };
            p.advanced.edges = Edges::Open;
            let c = 0.5 * n as f64 * dx;
            let plant = PlantSpec { kind: PlantKind::Porous, position_m: (c, c), height_m: h, breadth_m: w, porosity: beta, drag_coefficient: None };
            let f = bake(&p, &[plant]).unwrap();
            let (ux, uy) = (dir.to_radians().cos(), dir.to_radians().sin());
            (-10..=22)
                .map(|j| {
                    let x = j as f64 * h;
                    let (cx, cy) = (((c + x * ux) / dx).floor() as usize, ((c + x * uy) / dx).floor() as usize);
                    (j as f64, f.cells[cy * n as usize + cx][0] as f64)
                })
                .collect()
        };
        let recovered_at = |line: &[(f64, f64)]| -> f64 {
            let upwind = line.iter().filter(|(x, _)| *x <= -5.0).map(|v| v.1).fold(f64::MAX, f64::min);
            assert!(upwind > 0.999, "upwind factor {upwind}");
            line.iter().filter(|(x, _)| *x >= 1.0).find(|(_, v)| *v >= 0.9 * upwind).map_or(f64::INFINITY, |v| v.0)
        };
        for (dir, per_h) in [(0.0, 6.0), (30.0, 6.0), (200.0, 10.0), (90.0, 4.0)] {
            let line = centre_line(0.3, 0.3, 0.5, dir, per_h);
            let x90 = recovered_at(&line);
            let row: Vec<String> = line.iter().filter(|(x, _)| [2.0, 5.0, 10.0, 15.0, 20.0].contains(x)).map(|(x, v)| format!("{x} h: {v:.3}")).collect();
            println!("REFERENCE tussock, wind {dir}°, {per_h} cells per h: 90 % at {x90} h; {}", row.join(", "));
            assert!((5.0..=15.0).contains(&x90), "wind {dir}°: 90 % of the upwind shear at {x90} h");
            // Okin's form with either of REFERENCE's parameter sets reaches 90 % at 9–12 h
            // (the old product of Schlichting's decay and Okin's exponential: 6 h).
            assert!((9.0..=12.0).contains(&x90), "wind {dir}°: 90 % at {x90} h, Okin's 9–12 h");
        }
        for (h, w, beta) in [(0.15, 0.12, 0.5), (0.1, 0.08, 0.3), (0.3, 0.2, 0.7), (0.5, 0.5, 0.1)] {
            let line = centre_line(h, w, beta, 0.0, 6.0);
            let lee: Vec<f64> = line.iter().filter(|(x, _)| *x >= 1.0).map(|v| v.1).collect();
            assert!(lee.windows(2).all(|v| v[1] >= v[0] - 1e-6), "h {h}, β {beta}: lee factor not monotonic: {lee:?}");
            let x90 = recovered_at(&line);
            let row: Vec<String> = line.iter().filter(|(x, _)| [2.0, 5.0, 10.0, 15.0, 20.0].contains(x)).map(|(x, v)| format!("{x} h: {v:.3}")).collect();
            println!("tussock h {h}, w {w}, β {beta}: 90 % at {x90} h; {}", row.join(", "));
            assert!(x90 <= 15.0, "h {h}, β {beta}: 90 % only at {x90} h");
        }
    }

    /// A trunk's near field is potential flow's speed-up where it speeds the wind up — 1 + (R/r)²
    /// across the wind, 2 at the stem's side — and nothing in front of and behind the stem,
    /// inside it or beyond TRUNK_NEAR_RADII; it tapers without a step, is mirror-symmetric
    /// across the wind, and the bake applies it to the cells beside a trunk on the GPU's and
    /// CPU's grids alike (the factor there over the far field's is e^{−term}).
    #[test]
    fn trunk_near_field_is_potential_flow_where_it_speeds_the_wind_up() {
        let r0 = 0.05;
        let speed = |r: f64, deg: f64| {
            let t = deg.to_radians();
            (-trunk_near_field_log(r, r * t.cos(), r * t.sin(), r0)).exp()
        };
        for r in [1.01, 1.5, 2.0, 2.4] {
            let a = 1.0 / (r * r);
            assert!((speed(r * r0, 90.0) - (1.0 + a)).abs() < 1e-12, "r {r} R");
            // At 45° potential flow gives √(1 + a²).
            assert!((speed(r * r0, 45.0) - (1.0 + a * a).sqrt()).abs() < 1e-12, "r {r} R at 45°");
            assert_eq!(speed(r * r0, 0.0), 1.0, "behind the stem");
            assert_eq!(speed(r * r0, 180.0), 1.0, "in front of the stem");
            assert_eq!(speed(r * r0, 90.0), speed(r * r0, -90.0));
        }
        assert_eq!(speed(0.9 * r0, 90.0), 1.0, "inside the stem");
        assert_eq!(speed(TRUNK_NEAR_RADII * r0, 90.0), 1.0);
        // No step as the taper ends, and it falls monotonically across the taper.
        let mut last = speed(TRUNK_NEAR_FULL_RADII * r0, 90.0);
        for i in 1..=200 {
            let r = (TRUNK_NEAR_FULL_RADII + (TRUNK_NEAR_RADII - TRUNK_NEAR_FULL_RADII) * i as f64 / 200.0) * r0;
            let s = speed(r, 90.0);
            assert!(s <= last && last - s < 2e-3, "a step in the taper at {:.3} R: {last} → {s}", r / r0);
            last = s;
        }
        assert!(last == 1.0);
        // The bake: one trunk on an open field, the cell beside it against a cell 8 R away.
        let mut p = SandParams { width: 120, height: 120, cell_size_m: 0.01, ..Default::default() };
        p.advanced.edges = Edges::Open;
        let stem = PlantSpec { kind: PlantKind::Trunk, position_m: (0.605, 0.605), height_m: 0.4, breadth_m: 2.0 * r0, porosity: 0.0, drag_coefficient: None };
        let f = bake(&p, &[stem]).expect("a live trunk");
        let cell = |x: f64, y: f64| f.cells[(y / 0.01) as usize * 120 + (x / 0.01) as usize][0] as f64;
        let (beside, far) = (cell(0.605, 0.605 + 1.5 * r0), cell(0.605, 0.605 + 8.0 * r0));
        let ddy = ((0.605 + 1.5 * r0) / 0.01).floor() * 0.01 + 0.005 - 0.605;
        let want = speed(ddy.hypot(((0.605f64 / 0.01).floor() * 0.01 + 0.005 - 0.605).abs()), 90.0);
        assert!(beside > 1.3 * far && ((beside / far) / want - 1.0).abs() < 0.02, "beside {beside}, far {far}: ratio {} against potential flow's ~{want}", beside / far);
        assert!(f.cells.iter().all(|c| c[0] as f64 <= MAX_WIND_FACTOR));
    }

    #[test]
    fn wakes_never_reverse_the_wind_and_wrap() {
        let p = SandParams { width: 64, height: 32, cell_size_m: 0.05, ..Default::default() };
        // Thousands of overlapping plants, some straddling the corner.
        let plants: Vec<PlantSpec> = (0..2000)
            .map(|i| PlantSpec {
                kind: if i % 3 == 0 { PlantKind::Trunk } else { PlantKind::Porous },
                position_m: ((i % 7) as f64 * 0.01 - 0.02, (i % 5) as f64 * 0.01 - 0.02),
                height_m: 0.3,
                breadth_m: 0.2,
                porosity: 0.5,
                drag_coefficient: None,
            })
            .collect();
        let f = bake(&p, &plants).unwrap();
        assert!(f.cells.iter().all(|c| c[0] >= 0.0 && c[0] <= 1.0 && c[1] > 0.0 && (0.0..=1.0).contains(&c[2])));
        // The plant sits at the corner: its footprint shows up on all four corners of the grid.
        for i in [0usize, 63, 31 * 64, 31 * 64 + 63] {
            assert!(f.plant_of_cell[i] >= 0, "corner cell {i}");
        }
    }

    /// REFERENCE item 10: "setting β → 1 (no plant) must leave no deposit". A fully porous
    /// plant has no drag (Guan: C_d = 0), so no wake, no canopy slow-down, no trapping — and,
    /// since the partition counts a plant's frontal area by its drag, no cover: a dense field
    /// of them (λ = Σ b h / A = 0.037, seven times λ_min) bakes every cell as plant-free sand.
    /// Before the partition counted by drag it left those cells a wind factor of 0.60–0.64
    /// (the threshold × ~1.6). The same plants at β = 0.5 count λ × C_d(0.5) / C_d(0) = 0.713 λ.
    #[test]
    fn a_fully_porous_plant_is_no_plant() {
        let p = SandParams { width: 64, height: 64, cell_size_m: 0.02, ..Default::default() };
        let (lx, ly) = (1.28, 1.28);
        let cover = |porosity: f64| -> Vec<PlantSpec> {
            (0..20u32)
                .map(|i| {
                    let r = |j: u32| crate::rng::unit_open0(crate::rng::hash4(91, i, j, 0)) as f64;
                    PlantSpec { kind: PlantKind::Porous, position_m: (r(0) * lx, r(1) * ly), height_m: 0.06, breadth_m: 0.05, porosity, drag_coefficient: None }
                })
                .collect()
        };
        let lambda: f64 = cover(1.0).iter().map(|s| s.breadth_m * s.height_m).sum::<f64>() / (lx * ly);
        assert!(lambda > 7.0 * COVER_LAMBDA_MIN, "a dense cover: λ {lambda:.4}");
        let open = LaunchRatioTable::of(&p).at(p.friction_velocity_m_s) as f32;
        let f = bake(&p, &cover(1.0)).expect("live plants bake a field");
        for (i, c) in f.cells.iter().enumerate() {
            assert_eq!((c[0], c[2]), (1.0, open), "cell {i}: factor and launch ratio of plant-free sand");
        }
        assert!(f.plants.iter().all(|pl| pl.trap_per_m == 0.0), "a fully porous canopy traps nothing");
        for s in cover(0.5) {
            let want = s.breadth_m * s.height_m * guan_drag_coefficient(0.5) / guan_drag_coefficient(0.0);
            assert!((s.partition_area_m2() - want).abs() < 1e-15 && (want / (s.breadth_m * s.height_m) - 0.713).abs() < 0.001);
        }
    }

    #[test]
    fn no_plants_or_inert_plants_bake_nothing() {
        let p = SandParams::default();
        assert!(bake(&p, &[]).is_none());
        let inert = PlantSpec { kind: PlantKind::Porous, position_m: (0.5, 0.5), height_m: 0.0, breadth_m: 0.3, porosity: 0.5, drag_coefficient: None };
        assert!(bake(&p, &[inert]).is_none());
    }

    /// No steps from the bake (issue 13 item 3). A step between neighbouring cells keeps its
    /// size when the grid is refined; a continuous field's jumps halve. So, beyond 5 plant
    /// heights from every stem, the largest neighbour jump of the wind factor (wakes and the
    /// cover's partition) at 5 mm cells must be at most 0.65 × that at 1 cm (plus 1e-3), the
    /// factor's below 0.06 at 1 cm, and the launch probability's at 2.5 mm at most 0.65 × that
    /// at 5 mm (its onset at the threshold rises from 0 to the full rate within ~5 % of the
    /// factor, which 1 cm cells do not resolve in Okin's lee: 0.22 → 0.17 → 0.085 for Demo 3's
    /// plants at 1 cm → 5 mm → 2.5 mm, halving only from 5 mm) — for the Demo 3 and Demo 4
    /// plants and a random cover, in three wind directions, Bagnold's law, u* = 0.2 and 0.3
    /// m/s. The launch probability is the baked ratio times the cell's excess-stress share
    /// with grains in flight (the default mode: a fed bed stress 0.9 of the air's; the ratio
    /// of open sand's launch rate alone steps at the threshold, where Bagnold's law has no
    /// threshold term), and the ratio alone in the calibrated mode (tapered there).
    /// The old top-hat window with a hard λ_min switch stepped the cover's z0 by ×60 at its
    /// disc edge (ln z0 jump 4.1 at any resolution).
    #[test]
    fn bake_is_continuous_away_from_stems() {
        let demo3 = [(0.5, 0.64, 0.12, 0.1), (0.6, 1.9, 0.1, 0.08), (1.4, 1.3, 0.15, 0.12)];
        let demo4 = [(0.4, 0.4, 0.1, 0.08), (1.2, 0.5, 0.12, 0.1), (2.0, 0.35, 0.1, 0.08), (0.8, 1.2, 0.11, 0.09), (1.7, 1.3, 0.12, 0.1), (0.3, 2.0, 0.1, 0.08), (1.3, 2.1, 0.12, 0.1), (2.2, 1.9, 0.1, 0.08)];
        let random: Vec<(f64, f64, f64, f64)> = (0..12u32)
            .map(|i| {
                let r = |j: u32| crate::rng::unit_open0(crate::rng::hash4(77, i, j, 0)) as f64;
                (r(0) * 2.56, r(1) * 2.56, 0.05 + 0.1 * r(2), 0.04 + 0.08 * r(3))
            })
            .collect();
        let jumps = |plants: &[PlantSpec], n: usize, dir: f64, u: f64, calibrated: bool| -> (f64, f64) {
            let dx = 2.56 / n as f64;
            let mut p = SandParams { width: n as u32, height: n as u32, cell_size_m: dx, wind_direction_deg: dir, friction_velocity_m_s: u, ..Default::default() };
            p.advanced.flux_law = crate::physics::FluxLaw::Bagnold;
            if calibrated {
                p.advanced.splash = crate::params::SplashModel::Paper;
                p.advanced.wind_feedback = false;
            }
            let f = bake(&p, plants).unwrap();
            let k = crate::kernel::KernelParams::new(&p, 0.0);
            let mut fb = crate::feedback::FeedbackState::new(&k);
            for ub in fb.bed_shear.iter_mut() {
                *ub = 0.9f32.sqrt() * k.u_star;
            }
            let launch = |c: [f32; 4], cx: usize, cy: usize| -> f64 {
                let share = if calibrated { 1.0 } else { fb.cell_launch_share(&k, &crate::kernel::feedback_at(&k, (cx as f32 + 0.5) * k.cell_size, (cy as f32 + 0.5) * k.cell_size), c[0]) };
                (c[2] * share) as f64
            };
            let far = |cx: usize, cy: usize| {
                plants.iter().all(|s| {
                    let ox = min_image((cx as f64 + 0.5) * dx - s.position_m.0, 2.56);
                    let oy = min_image((cy as f64 + 0.5) * dx - s.position_m.1, 2.56);
                    (ox * ox + oy * oy).sqrt() > 5.0 * s.height_m
                })
            };
            let (mut jf, mut jr) = (0.0f64, 0.0f64);
            for cy in 0..n {
                for cx in 0..n {
                    let (nx, ny) = ((cx + 1) % n, (cy + 1) % n);
                    if !(far(cx, cy) && far(nx, cy) && far(cx, ny)) {
                        continue;
                    }
                    let a = f.cells[cy * n + cx];
                    for (b, bx, by) in [(f.cells[cy * n + nx], nx, cy), (f.cells[ny * n + cx], cx, ny)] {
                        jf = jf.max((a[0] - b[0]).abs() as f64);
                        jr = jr.max((launch(a, cx, cy) - launch(b, bx, by)).abs());
                    }
                }
            }
            (jf, jr)
        };
        for (name, set) in [("demo3", &demo3[..]), ("demo4", &demo4[..]), ("random", &random[..])] {
            let plants: Vec<PlantSpec> = set
                .iter()
                .map(|&(x, y, h, b)| PlantSpec { kind: PlantKind::Porous, position_m: (x, y), height_m: h, breadth_m: b, porosity: 0.5, drag_coefficient: Some(0.7) })
                .collect();
            // u* = 0.2 m/s (Demo 3's) puts the threshold contour of the launch ratio in the far wake.
            for (dir, u, calibrated) in [(0.0, 0.2, false), (30.0, 0.3, false), (200.0, 0.2, false), (0.0, 0.2, true)] {
                let (cf, cr) = jumps(&plants, 256, dir, u, calibrated);
                let (ff, fr) = jumps(&plants, 512, dir, u, calibrated);
                let (_, fr4) = jumps(&plants, 1024, dir, u, calibrated);
                assert!(cf < 0.06, "{name}, wind {dir}°: factor jump at 1 cm {cf:.4}");
                assert!(ff <= 0.65 * cf + 1e-3, "{name}, wind {dir}°: factor jumps do not shrink with the cell: {cf:.4} → {ff:.4}");
                assert!(fr4 <= 0.65 * fr + 1e-3, "{name}, wind {dir}°, u* {u}, calibrated {calibrated}: launch-probability jumps do not shrink with the cell: {cr:.4} → {fr:.4} → {fr4:.4}");
            }
        }
    }

    /// The cubic fit gives back a cubic, and the table reads 0 at the threshold, 1 at u*, is
    /// linear between nodes and is tapered only for Bagnold's law without feedback.
    #[test]
    fn launch_ratio_table_fits_and_reads() {
        let ys: Vec<f64> = (1..=16).map(|j| {
            let x = j as f64 / 16.0;
            0.3 - x + 2.0 * x * x + 0.5 * x * x * x
        }).collect();
        let c = cubic_fit(&ys).unwrap();
        for (got, want) in c.iter().zip([0.3, -1.0, 2.0, 0.5]) {
            assert!((got - want).abs() < 1e-9, "{c:?}");
        }
        assert!(cubic_fit(&[1.0, f64::NAN, 2.0, 3.0]).is_none());
        for (feedback, law) in [(true, physics::FluxLaw::Bagnold), (false, physics::FluxLaw::Kawamura), (false, physics::FluxLaw::Bagnold)] {
            let mut p = SandParams { friction_velocity_m_s: 0.3, ..Default::default() };
            p.advanced.wind_feedback = feedback;
            p.advanced.flux_law = law;
            let t = LaunchRatioTable::new(&p);
            assert_eq!(t.taper, !feedback && law == physics::FluxLaw::Bagnold);
            assert_eq!(t.at(t.u_t), 0.0);
            assert_eq!(t.at(0.3), 1.0);
            assert_eq!(t.at(0.5), 1.0, "above u* the ratio stays at the top node");
            let mid = t.u_t + 2.5 * t.du;
            let lin = 0.5 * (t.ratio[2] + t.ratio[3]) * if t.taper { threshold_taper(law, mid, 0.3, t.u_t) } else { 1.0 };
            assert!((t.at(mid) - lin).abs() < 1e-12);
            assert!(t.ratio.iter().all(|r| (0.0..=1.0).contains(r)));
        }
        let below = LaunchRatioTable::new(&SandParams { friction_velocity_m_s: 0.1, ..Default::default() });
        assert_eq!(below.at(0.3), 0.0, "nothing launches on a field below the threshold");
    }

    #[test]
    fn invalid_plants_name_the_field() {
        let mut s = PlantSpec { kind: PlantKind::Porous, position_m: (0.5, 0.5), height_m: 0.3, breadth_m: 0.3, porosity: 1.5, drag_coefficient: None };
        assert_eq!(s.validate(3).unwrap_err().field, "plants[3].porosity");
        s.porosity = 0.5;
        s.breadth_m = -1.0;
        assert_eq!(s.validate(0).unwrap_err().field, "plants[0].breadth_m");
        s.breadth_m = 0.3;
        s.position_m.0 = f64::NAN;
        assert_eq!(s.validate(0).unwrap_err().field, "plants[0].position_m");
    }

    #[test]
    fn drag_partition_table() {
        for (l, m) in [(0.01, 1.20), (0.02, 1.37), (0.05, 1.78), (0.10, 2.29)] {
            let g = threshold_multiplier(l);
            assert!((g - m).abs() / m < 0.01, "λ={l}: {g} vs {m}");
        }
    }
}
