//! Run setup shared by both backends (validation, flux-law calibration, kernel constants)
//! and the CPU backend that steps the CPU twins.

use crate::bed::SandBed;
pub use crate::feedback::FeedbackState;
use crate::kernel::{self, KernelParams};
use crate::params::{ParamError, SandParams};
use crate::passes::{self, Counters, Impact, Particle};
use crate::physics;
use crate::rng::{hash4, unit_open0};
use crate::vegetation::{self, PlantSpec, WindField};

/// Sets the kernel's vegetation flag and plant count for `field`.
pub fn apply_vegetation(k: &mut KernelParams, field: Option<&WindField>) {
    k.vegetation = u32::from(field.is_some());
    k.plant_count = field.map_or(0, |f| f.plants.len() as u32);
    k.max_cell_factor = vegetation::max_cell_factor(field.map_or(&[][..], |f| &f.plants[..]));
}

/// Result of calibrating the launch rate against the flux law.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// Fluid threshold u*t, m s⁻¹.
    pub threshold_m_s: f64,
    /// Target saturated flux q(u*) of the scene's law, kg m⁻¹ s⁻¹.
    pub target_flux_kg_m_s: f64,
    /// Mean downwind distance one launched quantum travels until it rests (all its hops and
    /// the chain of splashes it starts), over a flat bed in the undisturbed wind, m.
    pub transport_length_m: f64,
    /// Launches per square metre per second that give the target flux.
    pub launch_rate_m2_s: f64,
    /// Expected launches per cell per step.
    pub launch_prob: f64,
}

/// Everything both backends need before the first step.
#[derive(Clone, Debug)]
pub struct RunSetup {
    pub params: SandParams,
    pub kernel: KernelParams,
    pub calibration: Calibration,
}

impl RunSetup {
    /// Validates `params` and `bed`, calibrates the launch rate, builds the kernel constants.
    pub fn new(params: &SandParams, bed: &SandBed) -> Result<Self, ParamError> {
        params.validate()?;
        bed.validate(params.width, params.height)?;
        let calibration = calibrate(params);
        let kernel = KernelParams::new(params, calibration.launch_prob);
        Ok(Self { params: params.clone(), kernel, calibration })
    }
}

/// Mean transport length per launch by Monte Carlo over `advanced.calibration_chains` chains
/// (deterministic for the seed), then launch rate = q / (m_quantum × L).
pub fn calibrate(p: &SandParams) -> Calibration {
    let m = &p.advanced.materials;
    let ut = p.threshold();
    let q = if p.above_threshold() {
        physics::saturated_flux(p.advanced.flux_law, p.friction_velocity_m_s, ut, p.grain_diameter_m, m)
    } else {
        0.0
    };
    let k = KernelParams::new(p, 0.0);
    let l = if q > 0.0 && k.launch_speed >= k.rest_speed { transport_length(&k, p.advanced.calibration_chains) } else { 0.0 };
    let rate = if l > 1e-9 && l.is_finite() { q / (p.quantum_mass_kg() * l) } else { 0.0 };
    let prob = rate * p.cell_size_m * p.cell_size_m * p.dt_s;
    Calibration {
        threshold_m_s: ut,
        target_flux_kg_m_s: q,
        transport_length_m: l,
        launch_rate_m2_s: rate,
        launch_prob: if prob.is_finite() { prob.min(1.0e6) } else { 0.0 },
    }
}

/// The calibrated launch rate (launches m⁻² s⁻¹) of open sand of `p` at friction velocity
/// `u_star` instead of the scene's, from `chains` launch chains (the same chains at every
/// u*, so rates at neighbouring u* share their Monte-Carlo noise). What a sheltered cell
/// launches: [`crate::vegetation::LaunchRatioTable`].
pub fn launch_rate_at(p: &SandParams, u_star: f64, chains: u32) -> f64 {
    let mut q = p.clone();
    q.friction_velocity_m_s = u_star;
    q.advanced.calibration_chains = chains;
    calibrate(&q).launch_rate_m2_s
}

/// Flies `chains` launch chains over a flat, sand-covered bed at z = 0 with the run's own
/// integrator, dt and impact rules; returns the mean downwind distance per chain. With the
/// literature splash only the launched grain's own hops count (its ejecta are not flown):
/// there the splash cascade and the wind feedback, not this rate, set the steady flux.
pub fn transport_length(k: &KernelParams, chains: u32) -> f64 {
    let flat = [0.0f32, 0.0, 1.0];
    let max_steps = ((60.0 / k.dt) as u64).clamp(1, 2_000_000);
    let mut total = 0.0f64;
    for ch in 0..chains.max(1) {
        let key = hash4(k.seed, 0xCA11_B8A7, ch, 0);
        let r = |i: u32| unit_open0(hash4(key, i, 0, 0));
        let (mut p, mut v) = ([0.0f32; 3], passes::launch_velocity(k, k.launch_speed, r(2), r(3)));
        let mut step = 0u32;
        loop {
            let (mut p1, mut v1) = kernel::flight_step(k, &k.wind_ratio, p, v, &kernel::WindEnv::bare(k, 0.0), k.dt);
            if !p1.iter().chain(v1.iter()).all(|x| x.is_finite()) {
                break;
            }
            let mut rest = false;
            if p1[2] <= 0.0 {
                // Cut the step at the crossing, as `passes::advance_one` does.
                if p[2] > 0.0 {
                    let f = p[2] / (p[2] - p1[2]);
                    p1 = kernel::add(p, kernel::scale(kernel::sub(p1, p), f));
                    v1 = kernel::add(v, kernel::scale(kernel::sub(v1, v), f));
                }
                p1[2] = 0.0;
                if v1[2] < 0.0 {
                    match passes::impact_response(k, v1, flat, key, step, true).0 {
                        Impact::Rest => rest = true,
                        Impact::Rebound(n) | Impact::Splash(n) | Impact::Slide(n) => v1 = n,
                    }
                }
            }
            p = p1;
            v = v1;
            step += 1;
            if rest || step as u64 >= max_steps {
                total += ((p[0] * k.wind_dir_x + p[1] * k.wind_dir_y) as f64).max(0.0);
                break;
            }
        }
    }
    total / chains.max(1) as f64
}

/// The CPU backend: the same passes as the GPU, on both cores where it pays.
pub struct CpuSimulation {
    pub setup: RunSetup,
    pub bed: SandBed,
    pub particles: Vec<Particle>,
    pub counters: Counters,
    /// Steps done so far (the `step` word of every random draw).
    pub step: u32,
    /// Baked plants (None without plants; see [`CpuSimulation::set_plants`]).
    pub vegetation: Option<WindField>,
    /// Wind feedback state (grain-borne stress per tile and height bin).
    pub feedback: FeedbackState,
    /// Ejecta asked for by the last step's impacts, per cell, then the ejecta-weighted sums of
    /// their impact points (x, then y) in 1/1024 cell (literature splash; three blocks).
    pub pending_ejecta: Vec<u32>,
    /// Some cell of the baked plants can launch grains (`WindField::can_launch`; true without
    /// plants), kept from `set_plants` for `passes::entrain`.
    cells_can_launch: bool,
    collapse_dirty: bool,
    delta: Vec<i32>,
}

impl CpuSimulation {
    pub fn new(params: &SandParams, bed: SandBed) -> Result<Self, ParamError> {
        let setup = RunSetup::new(params, &bed)?;
        let cap = params.max_particles as usize;
        let feedback = FeedbackState::new(&setup.kernel);
        Ok(Self { setup, bed, particles: vec![Particle::default(); cap], counters: Counters::default(), step: 0, vegetation: None, feedback, pending_ejecta: vec![0; 3 * params.cell_count()], cells_can_launch: true, collapse_dirty: true, delta: Vec::new() })
    }

    /// Validates and bakes `plants` into the wind field; an empty or inert list removes it.
    pub fn set_plants(&mut self, plants: &[PlantSpec]) -> Result<(), ParamError> {
        for (i, p) in plants.iter().enumerate() {
            p.validate(i)?;
        }
        self.vegetation = vegetation::bake(&self.setup.params, plants);
        self.cells_can_launch = self.vegetation.as_ref().is_none_or(WindField::can_launch);
        apply_vegetation(&mut self.setup.kernel, self.vegetation.as_ref());
        self.feedback.tile_factor = crate::feedback::tile_wind_factors(&self.setup.kernel, self.vegetation.as_ref());
        self.collapse_dirty = true;
        Ok(())
    }

    pub fn kernel(&self) -> &KernelParams {
        &self.setup.kernel
    }

    /// Bed sand plus airborne grains (M quanta each), quanta: constant for the whole run on a
    /// periodic field, initial + inflow − outflow with open edges ([`Self::net_inflow`]).
    /// (Pending ejecta are still bed sand: they leave the bed only when launched.)
    pub fn total_sand(&self) -> u64 {
        self.bed.total_sand() + self.counters.airborne() * self.setup.kernel.quanta_per_grain as u64
    }

    /// Sand that came in minus sand that left across open edges so far, quanta (0 on a
    /// periodic field): `total_sand()` = initial + this, exactly.
    pub fn net_inflow(&self) -> i64 {
        let m = self.setup.kernel.quanta_per_grain as i64;
        m * (self.counters.inflow as i64 - self.counters.outflow as i64)
    }

    /// The bed with every grain still in flight landed in the cell under it (M quanta each):
    /// the whole sand of the run as a bed, e.g. to hand a CPU run over to the GPU or save it.
    pub fn bed_with_grains_landed(&self) -> SandBed {
        let mut bed = self.bed.clone();
        let k = &self.setup.kernel;
        for g in self.particles.iter().filter(|g| g.flags != passes::FREE) {
            bed.sand_q[passes::cell_of(k, g.pos)] += k.quanta_per_grain as i32;
        }
        bed
    }

    /// Runs `n` steps: entrain → advance → deposit → (every `collapse_interval_steps`) collapse.
    pub fn run_steps(&mut self, n: u32) {
        let mut k = self.setup.kernel;
        let interval = self.setup.params.advanced.collapse_interval_steps;
        let iters = self.setup.params.advanced.collapse_iterations;
        for _ in 0..n {
            let s = self.step;
            if passes::entrain(&k, s, &mut self.bed, &mut self.particles, &mut self.pending_ejecta, self.vegetation.as_ref(), self.cells_can_launch, &self.feedback, &mut self.counters) {
                self.collapse_dirty = true;
            }
            let mut drag = Vec::new();
            if self.counters.airborne() > 0 {
                let out = passes::advance(&k, s, &self.bed, self.vegetation.as_ref(), &self.feedback.wind_ratio, &mut self.particles);
                self.counters.add(&out.counters);
                out.add_ejecta_to(&mut self.pending_ejecta);
                drag = out.drag_dv;
                if passes::deposit(&k, &mut self.bed, &mut self.particles, &out.resting, &mut self.counters) {
                    self.collapse_dirty = true;
                }
            }
            // After the step's flights, as the GPU's end_step; the next step flies in it.
            self.feedback(&drag);
            k = self.setup.kernel;
            if (s + 1) % interval == 0 {
                for _ in 0..iters {
                    if !self.collapse_dirty {
                        break;
                    }
                    let moved = passes::collapse(&k, &mut self.bed, self.vegetation.as_ref(), &mut self.delta);
                    self.counters.collapse_iterations += 1;
                    self.counters.collapse_moved += moved;
                    self.collapse_dirty = moved > 0;
                }
            }
            self.step = self.step.wrapping_add(1);
        }
    }

    /// Owen's wind feedback: see [`FeedbackState`]. `drag` is empty after a step without
    /// grains in flight.
    fn feedback(&mut self, drag: &[i64]) {
        let k = &mut self.setup.kernel;
        if k.feedback != 1 {
            self.feedback.bed_shear_velocity_m_s = k.u_star;
            return;
        }
        let zeros;
        let drag = if drag.is_empty() {
            zeros = vec![0i64; self.feedback.tau_bins.len() * kernel::FEEDBACK_BINS];
            &zeros[..]
        } else {
            drag
        };
        self.feedback.step(k, drag);
        k.launch_prob = if self.feedback.open { self.setup.calibration.launch_prob as f32 } else { 0.0 };
    }

    /// Runs collapse iterations until nothing moves or `max_iters` is reached; returns the
    /// number of iterations that moved sand.
    pub fn relax(&mut self, max_iters: u32) -> u32 {
        let k = self.setup.kernel;
        for i in 0..max_iters {
            let moved = passes::collapse(&k, &mut self.bed, self.vegetation.as_ref(), &mut self.delta);
            self.counters.collapse_iterations += 1;
            self.counters.collapse_moved += moved;
            if moved == 0 {
                self.collapse_dirty = false;
                return i;
            }
        }
        max_iters
    }

    /// Number of non-finite values among airborne particles and bed heights right now.
    pub fn nonfinite_now(&self) -> u64 {
        self.particles
            .iter()
            .filter(|p| p.flags != passes::FREE)
            .map(|p| p.pos.iter().chain(p.vel.iter()).filter(|x| !x.is_finite()).count() as u64)
            .sum()
    }
}
