//! Speed against error: sweeps every knob that trades accuracy for speed, on both backends,
//! against references that can be defended, and writes `docs/speed-vs-error.md` plus the
//! Pareto plot `docs/speed-vs-error.svg`.
//!
//! cargo run --release --example speed_vs_error [-- --quick] [--out DIR]
//!
//! `--quick` shortens the scene runs (for a smoke run); the committed report is the full run.
//! Progress goes to stderr, one line per measured point.

use aeolian_model::analysis::{ripple_spectrum, rms_difference};
use aeolian_model::kernel::{self, KernelParams, WindEnv};
use aeolian_model::params::SplashModel;
use aeolian_model::scene::{self, Terrain};
use aeolian_model::vegetation::{self, PlantKind, PlantSpec};
use aeolian_model::*;
use bevy_aeolian::headless::{self, HeadlessOptions};
use bevy_aeolian::plugin::SandField;
use std::fmt::Write as _;
use std::time::Instant;

struct Progress {
    done: usize,
    total: usize,
    t0: Instant,
}

impl Progress {
    fn tick(&mut self, what: &str) {
        self.done += 1;
        eprintln!("[{:3}/{}] {:6.1} s  {what}", self.done, self.total, self.t0.elapsed().as_secs_f64());
    }
}

const REF_TRAJ: [(f64, f64, f64, f64, f64, f64, f64); 10] = kernel::REFERENCE_TRAJECTORIES;

fn kernel_for(d: f64, u: f64, integ: Integrator) -> KernelParams {
    let mut p = SandParams { grain_diameter_m: d, friction_velocity_m_s: u, ..Default::default() };
    p.advanced.integrator = integ;
    KernelParams::new(&p, 0.0)
}

use kernel::reference_hop as hop;

/// Single-thread flight steps per second of the integrator (a grain relaunched on landing).
fn flight_speed(integ: Integrator) -> f64 {
    let k = kernel_for(0.2e-3, 0.4, integ);
    let n = 2_000_000u32;
    let (mut p, mut v) = ([0.0f32, 0.0, 0.01], [2.0f32, 0.0, 0.5]);
    let t = Instant::now();
    for _ in 0..n {
        (p, v) = kernel::flight_step(&k, &k.wind_ratio, p, v, &WindEnv::bare(&k, 0.0), 0.004);
        if p[2] <= 0.0 || !p[2].is_finite() {
            p = [0.0, 0.0, 0.01];
            v = [2.0, 0.0, 0.5];
        }
    }
    std::hint::black_box((p, v));
    n as f64 / t.elapsed().as_secs_f64()
}

struct Curve {
    name: String,
    /// (speed, error, label)
    points: Vec<(f64, f64, String)>,
}

fn trajectories(md: &mut String, pr: &mut Progress) -> Vec<Curve> {
    let integs = [(Integrator::ExplicitEuler, "explicit Euler (paper eq. 3)"), (Integrator::Exponential, "exponential (default)"), (Integrator::Rk4, "RK4")];
    let dts_ms = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0];
    // Reference: RK4 at dt = 10 µs, per setup.
    let refs: Vec<[f64; 4]> = REF_TRAJ
        .iter()
        .map(|&(dmm, u, v0, ..)| hop(&kernel_for(dmm * 1e-3, u, Integrator::Rk4), (dmm * 1e-3) as f32, v0 as f32, 1e-5).unwrap())
        .collect();
    pr.tick("trajectory reference (RK4, dt = 10 µs)");
    let mut worst_table = 0.0f64;
    for (r, &(_, _, _, l, h, t, vi)) in refs.iter().zip(&REF_TRAJ) {
        for (a, b) in [(r[0], l), (r[1] * 100.0, h), (r[2], t), (r[3], vi)] {
            worst_table = worst_table.max((a / b - 1.0).abs());
        }
    }
    writeln!(md, "## 1. Grain trajectories: integrator × dt\n").unwrap();
    writeln!(md, "Reference: RK4 at dt = 10 µs in the same log wind (REFERENCE item 3 setup: start at z = d, 40°, until back at z = d). \
        It reproduces the REFERENCE table's ten trajectories within {:.1} % (worst of L, H, T, impact speed; the table itself used semi-implicit Euler at 0.1 ms). \
        Error = worst relative error over the ten setups and the four quantities. Speed = flight steps per second on one thread × dt \
        = simulated grain-seconds per wall-second.\n", worst_table * 100.0).unwrap();
    writeln!(md, "| integrator | dt (ms) | hop length | peak height | flight time | impact speed | worst | M steps/s (1 thread) | grain-s per wall-s |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|---|---|").unwrap();
    let mut curves = Vec::new();
    let mut cheapest: Vec<(String, f64, f64)> = Vec::new();
    for (integ, name) in integs {
        let sps = flight_speed(integ);
        let mut curve = Curve { name: name.to_string(), points: Vec::new() };
        let mut best_under: Option<(f64, f64)> = None;
        for dt in dts_ms {
            let mut e = [0.0f64; 4];
            let mut ok = true;
            for (r, &(dmm, u, v0, ..)) in refs.iter().zip(&REF_TRAJ) {
                match hop(&kernel_for(dmm * 1e-3, u, integ), (dmm * 1e-3) as f32, v0 as f32, (dt * 1e-3) as f32) {
                    Some(g) => {
                        for q in 0..4 {
                            e[q] = e[q].max((g[q] / r[q] - 1.0).abs());
                        }
                    }
                    None => ok = false,
                }
            }
            let worst = if ok { e.iter().cloned().fold(0.0, f64::max) } else { f64::INFINITY };
            let speed = sps * dt * 1e-3;
            let f = |x: f64| if x.is_finite() && ok { format!("{:.2} %", x * 100.0) } else { "unstable".into() };
            writeln!(md, "| {name} | {dt} | {} | {} | {} | {} | **{}** | {:.1} | {:.0} |", f(e[0]), f(e[1]), f(e[2]), f(e[3]), f(worst), sps / 1e6, speed).unwrap();
            if worst.is_finite() {
                curve.points.push((speed, worst.max(1e-5), format!("{dt}")));
                if worst < 0.01 && best_under.is_none_or(|(s, _)| speed > s) {
                    best_under = Some((speed, dt));
                }
            }
            pr.tick(&format!("trajectory {name} dt {dt} ms: worst {}", f(worst)));
        }
        if let Some((s, dt)) = best_under {
            cheapest.push((name.to_string(), dt, s));
        }
        curves.push(curve);
    }
    writeln!(md, "\nCheapest setting under 1 % trajectory error, per integrator (largest dt that stays under):\n").unwrap();
    for (n, dt, s) in &cheapest {
        writeln!(md, "- {n}: dt = {dt} ms, {s:.0} grain-s per wall-s").unwrap();
    }
    writeln!(md).unwrap();
    curves
}

fn flat_params(d: f64, u: f64, splash: SplashModel, feedback: bool) -> SandParams {
    let mut p = SandParams { width: 100, height: 16, cell_size_m: 0.02, grain_diameter_m: d, friction_velocity_m_s: u, dt_s: 0.004, max_particles: 1 << 20, ..Default::default() };
    p.advanced.splash = splash;
    p.advanced.wind_feedback = feedback;
    p
}

/// Runs `spin` then `avg` seconds on a flat bed; returns (mean flux, window fluxes, sim, wall s).
fn flat_run(p: &SandParams, spin: f64, avg: f64, windows: u32) -> (f64, Vec<f64>, CpuSimulation, f64) {
    let mut sim = CpuSimulation::new(p, SandBed::uniform(p.width, p.height, 100_000)).unwrap();
    let t = Instant::now();
    sim.run_steps((spin / p.dt_s).round() as u32);
    let c0 = sim.counters;
    let per = (avg / p.dt_s / windows as f64).round() as u32;
    let mut w = Vec::new();
    for _ in 0..windows {
        let a = sim.counters;
        sim.run_steps(per);
        w.push(scene::mean_flux(p, sim.counters.flux_pos_um - a.flux_pos_um, sim.counters.flux_neg_um - a.flux_neg_um, per as f64 * p.dt_s));
    }
    let q = scene::mean_flux(p, sim.counters.flux_pos_um - c0.flux_pos_um, sim.counters.flux_neg_um - c0.flux_neg_um, per as f64 * windows as f64 * p.dt_s);
    (q, w, sim, t.elapsed().as_secs_f64())
}

fn flux(md: &mut String, pr: &mut Progress, quick: bool) {
    let (spin, avg) = if quick { (3.0, 3.0) } else { (6.0, 8.0) };
    let d = 0.25e-3;
    writeln!(md, "## 2. Steady flux against the flux laws (d = 0.25 mm, flat 2 m × 0.32 m periodic bed, dt = 4 ms)\n").unwrap();
    writeln!(md, "Two modes. *Calibrated* (paper splash, no wind feedback): the launch rate is calibrated so the flux equals the scene's law (Bagnold here); the error is the calibration's. \
        *Literature* (default: literature splash + Owen wind feedback): the flux emerges from the splash cascade and the wind's slow-down; it is compared with the laws of REFERENCE item 2. \
        Spin-up {spin} s, average over {avg} s.\n").unwrap();
    writeln!(md, "| mode | u* (m/s) | q (kg/m/s) | Bagnold | Kok 2012 | error vs configured law | bed u* (m/s) | grains airborne | M particle-steps/s | sim-s per wall-s |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|").unwrap();
    for (mode, splash, fb) in [("calibrated", SplashModel::Paper, false), ("literature", SplashModel::Literature, true)] {
        let mut qs = Vec::new();
        for u in [0.3, 0.4, 0.5] {
            let p = flat_params(d, u, splash, fb);
            let (q, _, sim, wall) = flat_run(&p, spin, avg, 1);
            let m = p.advanced.materials;
            let ut = p.threshold();
            let bag = physics::saturated_flux(FluxLaw::Bagnold, u, ut, d, &m);
            let kok = physics::saturated_flux(FluxLaw::Kok2012, u, ut, d, &m);
            let err = q / sim.setup.calibration.target_flux_kg_m_s - 1.0;
            let steps = sim.step as f64;
            writeln!(md, "| {mode} | {u} | {q:.4} | {bag:.4} | {kok:.4} | {:+.1} % | {:.3} | {} | {:.2} | {:.2} |", err * 100.0, sim.feedback.bed_shear_velocity_m_s, sim.counters.airborne(),
                sim.counters.particle_steps as f64 / wall / 1e6, steps * p.dt_s / wall).unwrap();
            pr.tick(&format!("flux {mode} u* {u}: q {q:.4}"));
            qs.push(q);
        }
        writeln!(md, "| {mode} | q(0.5)/q(0.3) | **{:.2}** | 4.63 | 3.85 | | | | | |", qs[2] / qs[0]).unwrap();
    }
    writeln!(md, "\nREFERENCE item 2 test: q(0.4) must lie in 0.010–0.030 kg/m/s; a linear-in-u*² law gives q(0.5)/q(0.3) = 3.85 ± 10 % (u*it = 0.184), cubic-type laws ≥ 4.6.\n").unwrap();
}

fn budget(md: &mut String, pr: &mut Progress, quick: bool) {
    let (spin, avg) = if quick { (3.0, 3.0) } else { (5.0, 8.0) };
    let d = 0.25e-3;
    writeln!(md, "## 3. Particle budget: grains per quantum of sand, and the pool cap (literature mode, u* = 0.4 m/s)\n").unwrap();
    writeln!(md, "The number of simulated grains is set by the sand quantum (one grain = one quantum of bed height over a cell): a larger quantum means fewer, heavier grains — \
        faster, noisier. Noise = coefficient of variation of the flux over 8 windows; error = flux against the finest quantum. The pool cap (`max_particles`) throttles launches when full.\n").unwrap();
    writeln!(md, "| sand_quantum_m (µm) | max_particles | grains airborne | q (kg/m/s) | flux error vs finest | window noise (CV) | throttled + dropped per launch | M particle-steps/s | sim-s per wall-s |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|---|---|").unwrap();
    let mut rows = Vec::new();
    for (qm, cap) in [(0.5, 1u32 << 21), (1.0, 1 << 20), (2.0, 1 << 20), (4.0, 1 << 20), (8.0, 1 << 20), (1.0, 32768), (1.0, 8192)] {
        let mut p = flat_params(d, 0.4, SplashModel::Literature, true);
        p.advanced.sand_quantum_m = qm * 1e-6;
        p.max_particles = cap;
        let (q, w, sim, wall) = flat_run(&p, spin, avg, 8);
        let mean = w.iter().sum::<f64>() / w.len() as f64;
        let cv = (w.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (w.len() - 1) as f64).sqrt() / mean;
        let c = sim.counters;
        rows.push((qm, cap, c.airborne(), q, cv, (c.throttled + c.ejecta_dropped) as f64 / c.launches.max(1) as f64, c.particle_steps as f64 / wall / 1e6, sim.step as f64 * p.dt_s / wall));
        pr.tick(&format!("budget quantum {qm} µm cap {cap}: q {q:.4} cv {cv:.3}"));
    }
    let q_ref = rows[0].3;
    for (qm, cap, n, q, cv, thr, mps, sps) in rows {
        writeln!(md, "| {qm} | {cap} | {n} | {q:.4} | {:+.1} % | {:.3} | {thr:.3} | {mps:.2} | {sps:.2} |", (q / q_ref - 1.0) * 100.0, cv).unwrap();
    }
    writeln!(md).unwrap();
}

fn collapse(md: &mut String, pr: &mut Progress) {
    writeln!(md, "## 4. Avalanching: collapse iterations\n").unwrap();
    writeln!(md, "A 45° planar ramp (96 × 8 cells of 1 cm, repose 33.5°; periodic, so the ramp ends in a 0.96 m vertical cliff at the seam — the hardest part) relaxed by the conservative N8 collapse; residual = steepest neighbour slope − repose angle, \
        moved = sand that crossed an edge, as a fraction of what the fully relaxed run moves. The paper's eq. 4–5 rule moves nothing on a plane (REFERENCE deviation 11), so it has no row here.\n").unwrap();
    writeln!(md, "| iterations | residual slope above repose (°) | sand moved (fraction of converged) | M cell-updates/s |").unwrap();
    writeln!(md, "|---|---|---|---|").unwrap();
    let mut p = SandParams { width: 96, height: 8, friction_velocity_m_s: 0.0, ..Default::default() };
    p.repose_angle_deg = 33.5;
    let q = p.advanced.sand_quantum_m;
    let mut bed = SandBed::uniform(96, 8, 0);
    for i in 0..bed.cell_count() {
        bed.sand_q[i] = (10_000.0 + (i % 96) as f64 * p.cell_size_m / q) as i32;
    }
    let mut full = CpuSimulation::new(&p, bed.clone()).unwrap();
    full.relax(200_000);
    let moved_full = full.counters.collapse_moved as f64;
    let mut sim = CpuSimulation::new(&p, bed).unwrap();
    let mut done = 0u32;
    for n in [1u32, 3, 10, 30, 100, 300, 1000, 3000, 10000, 30000] {
        let t = Instant::now();
        sim.relax(n - done);
        let wall = t.elapsed().as_secs_f64();
        let ups = (n - done) as f64 * p.cell_count() as f64 / wall.max(1e-9);
        done = n;
        let res = sim.bed.max_slope_deg(p.cell_size_m, q) - p.repose_angle_deg;
        writeln!(md, "| {n} | {res:.2} | {:.3} | {:.1} |", sim.counters.collapse_moved as f64 / moved_full, ups / 1e6).unwrap();
        pr.tick(&format!("collapse {n} iterations: residual {res:.2}°"));
    }
    writeln!(md, "\nIn a running scene the collapse runs every `collapse_interval_steps` (default 10) with `collapse_iterations` (default 1): wind moves sand by far less than one repose \
        step per 10 steps, so one iteration keeps up; a freshly sculpted cliff needs the converged count above (GPU: gated, so a clean bed costs nothing).\n").unwrap();
}

fn wind(md: &mut String, pr: &mut Progress) {
    writeln!(md, "## 5. Wind: wake deficit against the closed form\n").unwrap();
    writeln!(md, "Momentum integral ∫(U∞ − U) dy / (U∞ C_D d) across the wake (closed form: exactly 0.5, REFERENCE item 7), numerically on 20 000 points, \
        for Schlichting's [1 − (y/b)^3/2]² profile as implemented, the seed paper's cube-root variant, and the baked wind texture (cell centres, after the smooth 0.9 cap and the 30 h fade) at several cell sizes. C_D = 0.77, d = 0.3 m.\n").unwrap();
    writeln!(md, "| profile | x / (C_D d) | momentum integral / (C_D d) | error |").unwrap();
    writeln!(md, "|---|---|---|---|").unwrap();
    let (cd, d) = (0.77f64, 0.3f64);
    for xm in [50.0f64, 200.0, 1000.0] {
        let x = xm * cd * d;
        let b = 10f64.sqrt() * vegetation::WAKE_BETA * (x * cd * d).sqrt();
        let n = 20_000;
        let (mut s32, mut s13) = (0.0, 0.0);
        for i in 0..n {
            let y = -1.2 * b + 2.4 * b * (i as f64 + 0.5) / n as f64;
            let dy = 2.4 * b / n as f64;
            s32 += vegetation::schlichting_deficit(cd, d, x, y) * dy;
            // Paper eq. 10 as transcribed: exponent 1/3 inside the square, same prefactor.
            let eta = (y / b).abs();
            if eta < 1.0 {
                s13 += 10f64.sqrt() / (18.0 * vegetation::WAKE_BETA) * (cd * d / x).sqrt() * (1.0 - eta.powf(1.0 / 3.0)).powi(2) * dy;
            }
        }
        writeln!(md, "| Schlichting 3/2 (implemented) | {xm} | {:.4} | {:+.2} % |", s32 / (cd * d), (s32 / (cd * d) / 0.5 - 1.0) * 100.0).unwrap();
        writeln!(md, "| paper cube root | {xm} | {:.4} | {:+.1} % |", s13 / (cd * d), (s13 / (cd * d) / 0.5 - 1.0) * 100.0).unwrap();
    }
    pr.tick("wake closed form");
    // The baked texture: one porous plant (h 0.3 m, breadth 0.3 m, β = 0.5 → C_D 0.77), deficit read
    // across a row of cells 3 m (10 h) downwind, factor = U/U∞ relative to an empty row far upwind.
    writeln!(md, "\nBaked wind texture, 10 h (3 m) downwind of a tussock (h = b = 0.3 m, β = 0.5): the texture's momentum deficit against the closed form at that distance \
        (x/(C_D d) = 13, inside the near wake where the far-wake formula is only a guide), and the bake cost.\n").unwrap();
    writeln!(md, "| cell (cm) | deficit integral / closed form | bake time per plant (ms) |").unwrap();
    writeln!(md, "|---|---|---|").unwrap();
    for cell in [0.01f64, 0.02, 0.04, 0.08] {
        let len = 8.0;
        let (w, h) = ((len / cell) as u32, (3.0 / cell) as u32);
        let p = SandParams { width: w, height: h, cell_size_m: cell, ..Default::default() };
        let plant = PlantSpec { kind: PlantKind::Porous, position_m: (1.0, 1.5), height_m: 0.3, breadth_m: 0.3, porosity: 0.5, drag_coefficient: None };
        let t = Instant::now();
        let f = vegetation::bake(&p, &[plant]).unwrap();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let xcell = ((1.0 + 3.0) / cell) as usize;
        let far = ((1.0 + 6.9) / cell) as usize % w as usize;
        let mut integral = 0.0;
        for y in 0..h as usize {
            let u = f.cells[y * w as usize + xcell][0] as f64;
            let u_inf = f.cells[y * w as usize + far][0] as f64;
            integral += (u_inf - u) / u_inf * cell;
        }
        let closed = 0.5 * cd * 0.3;
        writeln!(md, "| {} | {:.3} | {ms:.1} |", cell * 100.0, integral / closed).unwrap();
        pr.tick(&format!("wake baked at {} cm", cell * 100.0));
    }
    writeln!(md).unwrap();
}

fn ripple_scene(cell: f64, u: f64, secs: f64) -> (SandParams, CpuSimulation, f64) {
    let l = 1.28;
    let (w, h) = ((l / cell).round() as u32, (0.16 / cell).round() as u32);
    let sc = Scene {
        name: "ripples".into(),
        grid: (w, h),
        cell_size_m: cell,
        grain_diameter_m: 0.2e-3,
        friction_velocity_m_s: u,
        wind_direction_deg: 0.0,
        roughness_length_m: None,
        repose_angle_deg: 33.5,
        dt_s: 0.004,
        duration_s: secs,
        max_particles: 1 << 20,
        seed: 7,
        terrain: Terrain::Flat { perturbation_m: 1e-4 },
        bedrock_depth_m: 0.02,
        advanced: AdvancedParams {
            // Constant grain mass across resolutions: quantum height × cell area fixed (1 µm at 5 mm).
            sand_quantum_m: 1.0e-6 * (0.005 / cell).powi(2),
            ..Default::default()
        },
        plants: vec![],
    };
    let p = sc.params();
    let mut sim = CpuSimulation::new(&p, sc.build_bed(std::path::Path::new(".")).unwrap()).unwrap();
    let t = Instant::now();
    sim.run_steps((secs / p.dt_s).round() as u32);
    (p, sim, t.elapsed().as_secs_f64())
}

fn scene_resolution(md: &mut String, pr: &mut Progress, quick: bool) {
    let secs = if quick { 20.0 } else { 60.0 };
    writeln!(md, "## 6. Scene: grid resolution (ripple scene, d = 0.2 mm, u* = 0.3 m/s, 1.28 m × 0.16 m, {secs} s)\n").unwrap();
    writeln!(md, "The same scene at three cell sizes (grain mass held constant, so the number of grains is the same); the finest run is the reference. \
        Height error = rms difference of the surfaces after block-averaging onto the coarser grid (mean removed); the runs have independent random streams, so part of it is noise.\n").unwrap();
    writeln!(md, "| cell (mm) | cells | dominant λ (cm) | relief H (mm) | λ/H | rms height diff vs finest (mm) | λ error | sim-s per wall-s |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|---|").unwrap();
    let mut runs = Vec::new();
    for cell in [0.0025, 0.005, 0.01] {
        let (p, sim, wall) = ripple_scene(cell, 0.3, secs);
        pr.tick(&format!("scene cell {} mm", cell * 1e3));
        runs.push((cell, p, sim, wall));
    }
    let (_, p0, s0, _) = &runs[0];
    let ref_spec = ripple_spectrum(&s0.bed, p0.cell_size_m, p0.advanced.sand_quantum_m);
    for (cell, p, sim, wall) in &runs {
        let s = ripple_spectrum(&sim.bed, p.cell_size_m, p.advanced.sand_quantum_m);
        let diff = rms_difference(&s0.bed, p0.advanced.sand_quantum_m, &sim.bed, p.advanced.sand_quantum_m).unwrap_or(f64::NAN);
        writeln!(md, "| {} | {}×{} | {:.1} | {:.2} | {:.0} | {:.3} | {:+.0} % | {:.2} |", cell * 1e3, p.width, p.height, s.wavelength_m * 100.0, s.height_m * 1e3, s.index(), diff * 1e3,
            (s.wavelength_m / ref_spec.wavelength_m - 1.0) * 100.0, sim.step as f64 * p.dt_s / wall).unwrap();
    }
    writeln!(md).unwrap();
}

fn ripple_wind(md: &mut String, pr: &mut Progress, quick: bool) {
    let secs = if quick { 20.0 } else { 120.0 };
    writeln!(md, "## 7. Ripple wavelength against u* (REFERENCE item 9; paper Fig. 5 vs Fig. 6)\n").unwrap();
    writeln!(md, "Flat bed with 0.1 mm noise, d = 0.2 mm, 5 mm cells, 1.28 m × 0.16 m, {secs} s; literature splash + wind feedback (the paper's one-grain splash makes no ripples: its bed change per impact is zero).\n").unwrap();
    writeln!(md, "| u* (m/s) | dominant λ (cm) | power-weighted mean λ (cm) | relief H (mm) | λ/H | bed u* (m/s) | sim-s per wall-s |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|").unwrap();
    for u in [0.3, 0.45] {
        let (p, sim, wall) = ripple_scene(0.005, u, secs);
        let s = ripple_spectrum(&sim.bed, p.cell_size_m, p.advanced.sand_quantum_m);
        writeln!(md, "| {u} | {:.1} | {:.1} | {:.2} | {:.0} | {:.3} | {:.2} |", s.wavelength_m * 100.0, s.mean_wavelength_m * 100.0, s.height_m * 1e3, s.index(),
            sim.feedback.bed_shear_velocity_m_s, sim.step as f64 * p.dt_s / wall).unwrap();
        pr.tick(&format!("ripples u* {u}: λ {:.1} cm", s.wavelength_m * 100.0));
    }
    writeln!(md, "\nLiterature: impact ripples of 5–20 cm for this grain size, λ/H ≈ 15–20 (10–30 accepted), λ growing with u* (Andreotti et al. 2006; Walker 1981; Sharp 1963).\n").unwrap();
}

/// Demo 1's grains and bed at u* = 0.3 m/s on a 32 cm periodic patch of `cell_m` cells, run
/// for `bed_secs` of bed time with time-lapse `m` (so `bed_secs / m` simulated seconds) and
/// the downslope roll `roll` (grain diameters) and sand quantum `quantum_m` (the scene's 8 µm
/// if None); the 2-D ripple measures at the end.
fn ripple_knob_run(cell_m: f64, m: u32, roll: f64, quantum_m: Option<f64>, bed_secs: f64) -> (analysis::RippleMeasures, f64) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/scenes/demo1_ripples.ron");
    let mut sc = Scene::load(&path).expect("demo 1 scene");
    let n = (0.32 / cell_m).round() as u32;
    (sc.grid, sc.cell_size_m, sc.friction_velocity_m_s) = ((n, n), cell_m, 0.3);
    sc.advanced.morphological_acceleration = m;
    sc.advanced.rest_roll_length_grains = roll;
    if let Some(q) = quantum_m {
        // The pool grows with the grains in flight (one per quantum).
        sc.max_particles = (sc.max_particles as f64 * sc.advanced.sand_quantum_m / q).ceil() as u32;
        sc.advanced.sand_quantum_m = q;
    }
    let p = sc.params();
    let bed = sc.build_bed(path.parent().expect("scene dir")).expect("bed");
    let t = Instant::now();
    let mut sim = CpuSimulation::new(&p, bed).expect("valid");
    sim.run_steps((bed_secs / m as f64 / p.dt_s).round() as u32);
    let g = analysis::HeightGrid::from_bed(&sim.bed, cell_m, p.advanced.sand_quantum_m);
    (analysis::measure(&g, 0.0), t.elapsed().as_secs_f64())
}

/// Runs in section 9 (its progress ticks): the reference, four time-lapse factors, two
/// rolls, two cell sizes, two quanta.
const RIPPLE_KNOB_RUNS: usize = 11;

fn ripple_knobs(md: &mut String, pr: &mut Progress, quick: bool) {
    let bed_secs = if quick { 100.0 } else { 400.0 };
    writeln!(md, "## 9. Ripple knobs: time-lapse, downslope roll, cell size, sand quantum (issue 12)
").unwrap();
    writeln!(md, "Demo 1's grains (d = 0.15 mm, 8 µm quanta unless stated) at u* = 0.3 m/s on a 32 cm periodic patch with 0.2 mm of noise, {bed_secs} s of *bed* time (time-lapse M runs {bed_secs}/M simulated seconds), CPU backend. Errors are against the reference row of each block (M = 1 at 8 µm for the time-lapse and the quantum; the default roll 10 d and 2.5 mm cells at M = 8 for the roll and the cell size); one seed, so part of every error is run-to-run noise.\n").unwrap();
    writeln!(md, "| knob | value | λ (cm) | λ (cells) | A | C | defects/λ² | grid noise | ripple index | wall (s) | bed-s per wall-s | λ error | A error | index error |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|").unwrap();
    let row = |md: &mut String, knob: &str, value: &str, cell: f64, r: &(analysis::RippleMeasures, f64), reference: &analysis::RippleMeasures| {
        let (m, wall) = r;
        let err = |a: f64, b: f64| if b != 0.0 { format!("{:+.0} %", (a / b - 1.0) * 100.0) } else { "–".into() };
        writeln!(md, "| {knob} | {value} | {:.2} | {:.1} | {:.2} | {:.2} | {:.2} | {:.3} | {:.0} | {wall:.0} | {:.1} | {} | {} | {} |", m.wavelength_m * 100.0, m.wavelength_m / cell,
            m.anisotropy, m.coherence, m.defects_per_lambda2, m.grid_noise_fraction, m.ripple_index, bed_secs / wall,
            err(m.wavelength_m, reference.wavelength_m), err(m.anisotropy, reference.anisotropy), err(m.ripple_index, reference.ripple_index)).unwrap();
    };
    let reference = ripple_knob_run(0.0025, 1, 10.0, None, bed_secs);
    pr.tick("ripple knobs: M = 1");
    row(md, "time-lapse M", "1", 0.0025, &reference, &reference.0);
    let mut m8 = reference;
    for m in [2u32, 4, 8, 16] {
        let r = ripple_knob_run(0.0025, m, 10.0, None, bed_secs);
        pr.tick(&format!("ripple knobs: M = {m}"));
        row(md, "time-lapse M", &m.to_string(), 0.0025, &r, &reference.0);
        if m == 8 {
            m8 = r;
        }
    }
    for roll in [0.0, 40.0] {
        let r = ripple_knob_run(0.0025, 8, roll, None, bed_secs);
        pr.tick(&format!("ripple knobs: roll {roll}"));
        row(md, "roll (d), M = 8", &format!("{roll}"), 0.0025, &r, &m8.0);
    }
    for cell in [0.005, 0.01] {
        let r = ripple_knob_run(cell, 8, 10.0, None, bed_secs);
        pr.tick(&format!("ripple knobs: cell {cell}"));
        row(md, "cell (mm), M = 8", &format!("{}", cell * 1e3), cell, &r, &m8.0);
    }
    for q in [4e-6, 2e-6] {
        let r = ripple_knob_run(0.0025, 1, 10.0, Some(q), bed_secs);
        pr.tick(&format!("ripple knobs: quantum {q}"));
        row(md, "quantum (µm), M = 1", &format!("{}", q * 1e6), 0.0025, &r, &reference.0);
    }
    writeln!(md, "\nTime-lapse multiplies the bed's shot noise: each event moves M quanta while the smoothing that balances it grows only as M, so the cell-scale rms grows as √M (test `time_lapse::the_bed_changes_m_times_faster_and_sand_stays_exact`). \
        In the early, noise-seeded stage that larger noise seeds the instability at a larger amplitude, so relief grows sooner: \
        the ripple index and λ of M > 1 are not those of the M = 1 bed at the same bed time, while the pattern's organisation (A, C) stays within a few per cent. \
        The roll trades grid noise against relief; cells of 5 mm and 1 cm resolve λ by 7 and 3.5 cells, and at 1 cm the pattern loses its orientation (A 0.59). \
        A smaller quantum makes each simulated grain a smaller parcel of real grains (2.5 mm cells: 8 µm ≈ 17 grains, 2 µm ≈ 4) and so less shot noise for the same physics (the growth rates are the same: docs/validation.md, \"Ripple growth rate and shot noise\"): \
        at the same bed time the crests are straighter and the grid noise lower, at a cost that grows as 1/quantum.\n").unwrap();
}

fn backends(md: &mut String, pr: &mut Progress, quick: bool) -> Result<(), String> {
    let steps: u64 = if quick { 500 } else { 1500 };
    writeln!(md, "## 8. CPU against GPU, and substeps per frame\n").unwrap();
    let mut p = SandParams { width: 96, height: 32, cell_size_m: 0.005, grain_diameter_m: 0.2e-3, friction_velocity_m_s: 0.4, max_particles: 65536, ..Default::default() };
    p.advanced.collapse_interval_steps = 10;
    let mut bed = SandBed::uniform(96, 32, 20_000);
    for (i, s) in bed.sand_q.iter_mut().enumerate() {
        *s += (rng::hash4(8, i as u32, 0, 0) % 100) as i32;
    }
    let t = Instant::now();
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.run_steps(steps as u32);
    let cpu_wall = t.elapsed().as_secs_f64();
    pr.tick("backend CPU");
    let c = sim.counters;
    let flux = |c: &Counters| c.flux_pos_um as f64 - c.flux_neg_um as f64;
    writeln!(md, "Literature mode, 96 × 32 cells of 5 mm, d = 0.2 mm, u* = 0.4 m/s, {steps} steps of 4 ms from the same bed and seed. The GPU runs the same random streams, \
        but float rounding differs (WGSL `log`/`exp` vs libm), so trajectories diverge after a few hops and agreement is statistical; collapse alone is bit-identical (GPU test).\n").unwrap();
    writeln!(md, "| backend | substeps per frame | wall (s) | sim-s per wall-s | M particle-steps/s | flux / CPU flux | ejecta per impact | bed u* (m/s) | sand drift (quanta) |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|---|---|").unwrap();
    writeln!(md, "| CPU ({} threads) | – | {cpu_wall:.1} | {:.2} | {:.2} | 1 | {:.3} | {:.3} | {} |", rayon_threads(), steps as f64 * p.dt_s / cpu_wall, c.particle_steps as f64 / cpu_wall / 1e6,
        c.ejections as f64 / c.impacts as f64, sim.feedback.bed_shear_velocity_m_s, sim.total_sand() as i64 - bed.total_sand() as i64).unwrap();
    let mut adapter = String::new();
    for sub in [1u32, 10, 100] {
        let n = if sub == 1 { steps.min(300) } else { steps };
        let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: sub, log: false, ..Default::default() })?;
        headless::start(&mut app, SandField { params: p.clone(), initial_bed: bed.clone() });
        let t = Instant::now();
        headless::run_steps(&mut app, n, |_| {})?;
        let wall = t.elapsed().as_secs_f64();
        let st = headless::stats(&app);
        let sand = headless::read_heights(&mut app)?;
        let g = st.stats.counters;
        let drift = sand.iter().map(|&v| v as i64).sum::<i64>() + g.airborne() as i64 - bed.total_sand() as i64;
        adapter = st.adapter.clone();
        let ratio = if n == steps { format!("{:.3}", flux(&g) / flux(&c)) } else { format!("({n} steps)") };
        writeln!(md, "| GPU | {sub} | {wall:.1} | {:.2} | {:.2} | {ratio} | {:.3} | {:.3} | {drift} |", n as f64 * p.dt_s / wall, g.particle_steps as f64 / wall / 1e6,
            g.ejections as f64 / g.impacts.max(1) as f64, st.stats.bed_shear_velocity_m_s).unwrap();
        pr.tick(&format!("backend GPU substeps {sub}"));
    }
    writeln!(md, "\nGPU adapter: {adapter}. Substeps only batch steps into frames: results are identical for any substep count (the GPU determinism test), so the choice is frame time against simulated time per frame.\n").unwrap();
    Ok(())
}

/// Reruns one CPU-only section and replaces it (from its `## N.` heading to the next `## `)
/// in `OUT/speed-vs-error.md`, so a changed knob does not need the whole 30-minute report.
fn splice_section(n: &str, out: &str, quick: bool) -> Result<(), String> {
    let mut pr = Progress { done: 0, total: RIPPLE_KNOB_RUNS, t0: Instant::now() };
    let mut section = String::new();
    match n {
        "2" => flux(&mut section, &mut pr, quick),
        "9" => ripple_knobs(&mut section, &mut pr, quick),
        other => return Err(format!("--section {other}: only sections 2 and 9 (CPU only) can be rerun alone")),
    }
    let path = format!("{out}/speed-vs-error.md");
    let md = std::fs::read_to_string(&path).map_err(|e| format!("{path}: {e}"))?;
    let head = format!("## {n}. ");
    let merged = match md.find(&head) {
        Some(start) => {
            let end = md[start + head.len()..].find("\n## ").map_or(md.len(), |e| start + head.len() + e + 1);
            format!("{}{section}{}", &md[..start], &md[end..])
        }
        None => format!("{md}\n{section}"),
    };
    std::fs::write(&path, merged).map_err(|e| e.to_string())?;
    eprintln!("spliced section {n} into {path} in {:.0} s", pr.t0.elapsed().as_secs_f64());
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// Log–log Pareto plot: speed on x, error on y, one polyline per curve, points labelled.
fn svg(curves: &[Curve], title: &str, xlabel: &str, ylabel: &str) -> String {
    let (w, h, ml, mr, mt, mb) = (760.0, 480.0, 80.0, 220.0, 40.0, 60.0);
    let pts: Vec<(f64, f64)> = curves.iter().flat_map(|c| c.points.iter().map(|p| (p.0, p.1))).collect();
    let (mut x0, mut x1) = (f64::MAX, f64::MIN);
    let (mut y0, mut y1) = (f64::MAX, f64::MIN);
    for (x, y) in &pts {
        x0 = x0.min(x.log10());
        x1 = x1.max(x.log10());
        y0 = y0.min(y.log10());
        y1 = y1.max(y.log10());
    }
    let (x0, x1, y0, y1) = (x0.floor(), x1.ceil(), y0.floor(), y1.ceil().max(y0.floor() + 1.0));
    let sx = |x: f64| ml + (x.log10() - x0) / (x1 - x0) * (w - ml - mr);
    let sy = |y: f64| mt + (1.0 - (y.log10() - y0) / (y1 - y0)) * (h - mt - mb);
    let colors = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e"];
    let mut s = format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n");
    writeln!(s, "<text x=\"{}\" y=\"24\" font-size=\"15\">{title}</text>", ml).unwrap();
    for e in (x0 as i32)..=(x1 as i32) {
        let x = sx(10f64.powi(e));
        writeln!(s, "<line x1=\"{x}\" y1=\"{mt}\" x2=\"{x}\" y2=\"{}\" stroke=\"#ddd\"/><text x=\"{x}\" y=\"{}\" text-anchor=\"middle\">1e{e}</text>", h - mb, h - mb + 16.0).unwrap();
    }
    for e in (y0 as i32)..=(y1 as i32) {
        let y = sy(10f64.powi(e));
        writeln!(s, "<line x1=\"{ml}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">1e{e}</text>", w - mr, ml - 6.0, y + 4.0).unwrap();
    }
    writeln!(s, "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{xlabel}</text>", (ml + w - mr) / 2.0, h - 18.0).unwrap();
    writeln!(s, "<text transform=\"translate(20,{}) rotate(-90)\" text-anchor=\"middle\">{ylabel}</text>", (mt + h - mb) / 2.0).unwrap();
    for (i, c) in curves.iter().enumerate() {
        let col = colors[i % colors.len()];
        let path: Vec<String> = c.points.iter().map(|p| format!("{:.1},{:.1}", sx(p.0), sy(p.1))).collect();
        writeln!(s, "<polyline fill=\"none\" stroke=\"{col}\" stroke-width=\"2\" points=\"{}\"/>", path.join(" ")).unwrap();
        for p in &c.points {
            writeln!(s, "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3.5\" fill=\"{col}\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" fill=\"{col}\">{}</text>", sx(p.0), sy(p.1), sx(p.0) + 5.0, sy(p.1) - 5.0, p.2).unwrap();
        }
        let ly = mt + 20.0 + i as f64 * 20.0;
        writeln!(s, "<line x1=\"{}\" y1=\"{ly}\" x2=\"{}\" y2=\"{ly}\" stroke=\"{col}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{}\">{}</text>", w - mr + 12.0, w - mr + 36.0, w - mr + 42.0, ly + 4.0, c.name).unwrap();
    }
    s.push_str("</svg>\n");
    s
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let out = args.iter().position(|a| a == "--out").and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| "docs".into());
    // --section 2 or 9: rerun only that section and splice it into the existing report.
    if let Some(n) = args.iter().position(|a| a == "--section").and_then(|i| args.get(i + 1)) {
        return splice_section(n, &out, quick);
    }
    headless::check_vulkan_available()?;
    let mut pr = Progress { done: 0, total: 1 + 21 + 6 + 7 + 10 + 5 + 3 + 2 + 4 + RIPPLE_KNOB_RUNS, t0: Instant::now() };
    let mut md = String::new();
    writeln!(md, "# Speed against error\n").unwrap();
    writeln!(md, "Generated by `cargo run --release --example speed_vs_error{}` on {} CPU threads{}. Every number below was measured by that run; \
        timings are for this machine (see the GPU adapter in section 8).\n", if quick { " -- --quick" } else { "" }, rayon_threads(), if quick { " (quick mode: shortened runs)" } else { "" }).unwrap();
    writeln!(md, "![speed against error](speed-vs-error.svg)\n").unwrap();
    let curves = trajectories(&mut md, &mut pr);
    flux(&mut md, &mut pr, quick);
    budget(&mut md, &mut pr, quick);
    collapse(&mut md, &mut pr);
    wind(&mut md, &mut pr);
    scene_resolution(&mut md, &mut pr, quick);
    ripple_wind(&mut md, &mut pr, quick);
    backends(&mut md, &mut pr, quick)?;
    ripple_knobs(&mut md, &mut pr, quick);
    std::fs::create_dir_all(&out).map_err(|e| format!("{out}: {e}"))?;
    let svg_text = svg(&curves, "Grain trajectories: speed against error (labels: dt in ms)", "simulated grain-seconds per wall-second (1 thread)", "worst relative error (L, H, T, impact speed)");
    std::fs::write(format!("{out}/speed-vs-error.svg"), svg_text).map_err(|e| e.to_string())?;
    std::fs::write(format!("{out}/speed-vs-error.md"), &md).map_err(|e| e.to_string())?;
    eprintln!("wrote {out}/speed-vs-error.md and {out}/speed-vs-error.svg in {:.0} s", pr.t0.elapsed().as_secs_f64());
    Ok(())
}
