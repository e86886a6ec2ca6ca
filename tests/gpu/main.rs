//! GPU integration tests: the Bevy plugin's compute passes on a real Vulkan device (lavapipe
//! on CPU-only machines) against their CPU twins in `aeolian_model`.
//!
//! One binary, `harness = false`: GPU apps run one at a time on the main thread. A missing
//! Vulkan driver is a failure with install instructions, never a silent skip.

use aeolian_model::passes::Counters;
use aeolian_model::*;
use bevy_aeolian::headless::{self, HeadlessOptions};
use bevy_aeolian::plugin::{SandField, SandStatus};
use std::time::Instant;

mod editor;
mod fields;
mod render;
mod wind_bake;

struct GpuRun {
    sand_q: Vec<i32>,
    counters: Counters,
    adapter: String,
    bed_shear: f32,
    /// Quanta each grain in flight carries (the time-lapse M).
    quanta_per_grain: u64,
}

fn gpu_run(p: &SandParams, bed: &SandBed, steps: u64, substeps: u32) -> GpuRun {
    gpu_run_with_plants(p, bed, &[], steps, substeps)
}

fn gpu_run_with_plants(p: &SandParams, bed: &SandBed, plants: &[PlantSpec], steps: u64, substeps: u32) -> GpuRun {
    let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: substeps, log: false, ..Default::default() }).unwrap_or_else(|e| panic!("{e}"));
    headless::spawn_plants(&mut app, plants);
    let status = headless::start(&mut app, SandField { params: p.clone(), initial_bed: bed.clone() });
    assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
    headless::run_steps(&mut app, steps, |_| {}).unwrap();
    let sand_q = headless::read_heights(&mut app).unwrap();
    let st = headless::stats(&app);
    let quanta_per_grain = st.setup.as_ref().map_or(1, |s| s.kernel.quanta_per_grain as u64);
    GpuRun { sand_q, counters: st.stats.counters, adapter: st.adapter, bed_shear: st.stats.bed_shear_velocity_m_s, quanta_per_grain }
}

fn cpu_run(p: &SandParams, bed: &SandBed, steps: u32) -> CpuSimulation {
    let mut sim = CpuSimulation::new(p, bed.clone()).unwrap();
    sim.run_steps(steps);
    sim
}

fn small(w: u32, h: u32, u_star: f64) -> SandParams {
    SandParams { width: w, height: h, friction_velocity_m_s: u_star, max_particles: 4096, ..Default::default() }
}

fn rough_bed(w: u32, h: u32, depth: i32, amp: u32, seed: u32) -> SandBed {
    let mut b = SandBed::uniform(w, h, depth);
    for (i, s) in b.sand_q.iter_mut().enumerate() {
        *s += (rng::hash4(seed, i as u32, 0, 0) % amp.max(1)) as i32;
    }
    b
}

/// bed + M × airborne = initial + M × (inflow − outflow) (the open-edge counters are 0 on a
/// periodic field), no negative sand, no non-finite grain.
fn assert_conserved(name: &str, bed: &SandBed, r: &GpuRun) {
    let m = r.quanta_per_grain as i64;
    let airborne_q = r.counters.airborne() as i64 * m;
    let net_in = m * (r.counters.inflow as i64 - r.counters.outflow as i64);
    assert_eq!(r.sand_q.iter().map(|&v| v as i64).sum::<i64>() + airborne_q, bed.total_sand() as i64 + net_in, "{name}: sand not conserved");
    assert!(r.sand_q.iter().all(|&s| s >= 0), "{name}: negative sand");
    assert_eq!(r.counters.nonfinite, 0, "{name}: non-finite grains");
}

fn collapse_matches_cpu_bit_for_bit() {
    let mut p = small(45, 31, 0.0);
    p.advanced.collapse_interval_steps = 1;
    p.advanced.collapse_iterations = 4;
    let mut bed = SandBed::uniform(45, 31, 0);
    for i in 0..bed.cell_count() {
        bed.sand_q[i] = (rng::hash4(11, i as u32, 1, 2) % 60_000) as i32;
        bed.bedrock_q[i] = (rng::hash4(11, i as u32, 3, 4) % 30_000) as i32;
    }
    let gpu = gpu_run(&p, &bed, 60, 16);
    let cpu = cpu_run(&p, &bed, 60);
    assert!(cpu.counters.collapse_moved > 0, "terrain must avalanche");
    assert_eq!(gpu.sand_q, cpu.bed.sand_q, "GPU collapse differs from CPU");
    assert_eq!(gpu.counters.collapse_moved, cpu.counters.collapse_moved);
    assert_eq!(gpu.counters.collapse_iterations, cpu.counters.collapse_iterations);
    println!("    adapter: {}; moved {} quanta in {} iterations", gpu.adapter, cpu.counters.collapse_moved, cpu.counters.collapse_iterations);
}

fn planar_ramp_relaxes_on_gpu() {
    let mut p = small(48, 6, 0.0);
    p.advanced.collapse_interval_steps = 1;
    p.advanced.collapse_iterations = 64;
    let (dx, q) = (p.cell_size_m, p.advanced.sand_quantum_m);
    let mut bed = SandBed::uniform(48, 6, 0);
    for i in 0..bed.cell_count() {
        bed.sand_q[i] = (10_000.0 + (i % 48) as f64 * dx / q) as i32;
    }
    let gpu = gpu_run(&p, &bed, 600, 50);
    let relaxed = SandBed { sand_q: gpu.sand_q.clone(), ..bed.clone() };
    let slope = relaxed.max_slope_deg(dx, q);
    assert!(slope <= p.repose_angle_deg + 0.1, "max slope {slope}°");
    assert_eq!(relaxed.total_sand(), bed.total_sand());
    let cpu = cpu_run(&p, &bed, 600);
    assert_eq!(gpu.sand_q, cpu.bed.sand_q);
    println!("    45° ramp → {slope:.2}° after {} iterations", gpu.counters.collapse_iterations);
}

fn sand_conserved_over_1000_steps_with_and_without_collapse() {
    for iters in [0u32, 1, 3] {
        let mut p = small(48, 40, 0.4);
        p.advanced.collapse_interval_steps = 1;
        p.advanced.collapse_iterations = iters;
        let bed = rough_bed(48, 40, 20_000, 400, 3);
        let r = gpu_run(&p, &bed, 1000, 100);
        assert_conserved("1000 steps", &bed, &r);
        assert!(r.counters.launches > 1000 && r.counters.deposits > 500, "{:?}", r.counters);
        assert_eq!(r.counters.deposits + r.counters.airborne(), r.counters.launches);
    }
}

/// The march's shortcut (a step above the bounds of the bed tiles it crosses skips the marched
/// landing test) is exact: a run with it equals a run without it bit for bit, on fine cells
/// where most steps near the bed span many cells. A flat bed without collapse, periodic and
/// open with inflow, holds the bounds only by the raises of deposits (any deposit tops its
/// tile); a rough bed with collapse every 5 steps also by collapse's raises and the rebuilds.
fn march_shortcut_changes_nothing() {
    use std::sync::atomic::Ordering;
    for (edges, rough) in [(Edges::Periodic, false), (Edges::Open, false), (Edges::Periodic, true)] {
        let mut p = small(64, 48, 0.4);
        p.cell_size_m = 0.00125;
        p.max_particles = 8192;
        p.advanced.edges = edges;
        if edges == Edges::Open {
            // Incoming grains keep landing on the small open patch.
            p.advanced.inflow_flux_kg_m_s = 0.02;
        }
        p.advanced.collapse_interval_steps = if rough { 5 } else { 100_000 };
        // Each deposit tops its tile by 10 quanta: a bound it failed to raise shows at once.
        p.advanced.morphological_acceleration = if rough { 1 } else { 10 };
        let bed = if rough { rough_bed(64, 48, 200_000, 30_000, 3) } else { SandBed::uniform(64, 48, 200_000) };
        let on = gpu_run(&p, &bed, 600, 50);
        bevy_aeolian::gpu::MARCH_SHORTCUT.store(false, Ordering::Relaxed);
        let off = std::panic::catch_unwind(|| gpu_run(&p, &bed, 600, 50));
        bevy_aeolian::gpu::MARCH_SHORTCUT.store(true, Ordering::Relaxed);
        let off = off.unwrap_or_else(|e| std::panic::resume_unwind(e));
        let name = format!("{edges:?}, {}", if rough { "rough bed, collapse" } else { "flat bed" });
        println!("    {name}: {} impacts, {} deposits, {} collapse moves", on.counters.impacts, on.counters.deposits, on.counters.collapse_moved);
        assert!(on.counters.impacts > 10_000 && on.counters.deposits > 1_000, "{name}: the run must land and deposit grains");
        assert!(!rough || on.counters.collapse_moved > 0, "{name}: the bed must avalanche");
        assert_eq!(on.counters, off.counters, "{name}: the shortcut changed the counters");
        assert_eq!(on.sand_q, off.sand_q, "{name}: the shortcut changed the bed");
        assert_conserved(&name, &bed, &on);
    }
}

fn same_seed_same_heights_other_seed_differs() {
    let p = small(40, 40, 0.4);
    let bed = rough_bed(40, 40, 20_000, 400, 1);
    let a = gpu_run(&p, &bed, 400, 50);
    let b = gpu_run(&p, &bed, 400, 100);
    assert_eq!(a.sand_q, b.sand_q, "same seed (different substeps per frame) must be bit-identical");
    assert_eq!(a.counters, b.counters);
    let mut p2 = p.clone();
    p2.seed = 99;
    let c = gpu_run(&p2, &bed, 400, 50);
    assert_ne!(a.sand_q, c.sand_q);
    // Open edges with inflow too (the incoming grains once read a bed cell that another
    // entrainment group was launching from, and runs differed).
    let mut q = p.clone();
    q.advanced.edges = Edges::Open;
    q.advanced.inflow_flux_kg_m_s = 0.02;
    let a = gpu_run(&q, &bed, 400, 50);
    let b = gpu_run(&q, &bed, 400, 100);
    assert!(a.counters.inflow > 0);
    assert_eq!(a.sand_q, b.sand_q, "open edges with inflow: same seed must be bit-identical");
    assert_eq!(a.counters, b.counters);
}

/// The GPU and CPU run the same model but not the same bits (f32 transcendentals differ by
/// ulps, and each grain's path is chaotic), so their statistics must agree: 5 % covers the
/// Monte-Carlo noise of ~10⁵ launches (≈ 0.3 %) with room for the bed's feedback.
fn saltation_statistics_match_cpu() {
    let mut p = small(64, 64, 0.35);
    p.max_particles = 16384;
    let bed = rough_bed(64, 64, 40_000, 200, 5);
    let steps = 1500;
    let g = gpu_run(&p, &bed, steps, 100);
    let c = cpu_run(&p, &bed, steps as u32).counters;
    assert_conserved("statistics", &bed, &g);
    let hop = |c: &Counters| (c.flux_pos_um as f64 - c.flux_neg_um as f64) / c.impacts as f64;
    let flux = |c: &Counters| c.flux_pos_um as f64 - c.flux_neg_um as f64;
    let rel = |a: f64, b: f64| (a - b).abs() / b;
    println!("    launches gpu {} cpu {}; hop {:.4} vs {:.4} m; flux ratio {:.4}",
        g.counters.launches, c.launches, hop(&g.counters) * 1e-6, hop(&c) * 1e-6, flux(&g.counters) / flux(&c));
    assert!(rel(g.counters.launches as f64, c.launches as f64) < 0.05);
    assert!(rel(hop(&g.counters), hop(&c)) < 0.05);
    assert!(rel(flux(&g.counters), flux(&c)) < 0.05);
    assert!(rel(g.counters.splashes as f64, c.splashes as f64) < 0.10);
}

/// The literature splash (ejecta launched by the next entrain) and Owen's wind feedback
/// (drag sums → wind ratios in end_step) against their CPU twins: same statistics, same
/// feedback-reduced bed shear, exact conservation.
fn literature_splash_and_feedback_match_cpu() {
    let mut p = small(96, 32, 0.4);
    p.max_particles = 65536;
    p.grain_diameter_m = 0.2e-3;
    p.cell_size_m = 0.005;
    p.advanced.splash = params::SplashModel::Literature;
    p.advanced.wind_feedback = true;
    let bed = rough_bed(96, 32, 20_000, 100, 8);
    let steps = 1500; // 6 s: the feedback reaches its steady state in ~2 s
    let g = gpu_run(&p, &bed, steps, 100);
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.run_steps(steps as u32);
    let c = sim.counters;
    assert_conserved("literature", &bed, &g);
    let rel = |a: f64, b: f64| (a - b).abs() / b;
    let per_impact = |c: &Counters| c.ejections as f64 / c.impacts as f64;
    let flux = |c: &Counters| c.flux_pos_um as f64 - c.flux_neg_um as f64;
    let cpu_shear = sim.feedback.bed_shear_velocity_m_s;
    println!("    ejections gpu {} cpu {}; ejecta/impact {:.3} vs {:.3}; flux ratio {:.3}; bed u* {:.3} vs {:.3} m/s",
        g.counters.ejections, c.ejections, per_impact(&g.counters), per_impact(&c), flux(&g.counters) / flux(&c), g.bed_shear, cpu_shear);
    assert!(c.ejections > 10_000, "{c:?}");
    // Every ejectum asked for is launched, dropped, or still pending from the last step.
    let pending = g.counters.ejecta_requested.checked_sub(g.counters.ejections + g.counters.ejecta_dropped).expect("more ejecta launched than asked for");
    assert!(pending < 5_000, "{pending} ejecta pending after one step");
    assert!(rel(per_impact(&g.counters), per_impact(&c)) < 0.05);
    assert!(rel(flux(&g.counters), flux(&c)) < 0.10);
    assert!(rel(g.bed_shear as f64, cpu_shear as f64) < 0.05);
    // The feedback must have weakened the bed shear below u* (Owen), but not to zero.
    assert!(g.bed_shear < 0.8 * 0.4 && g.bed_shear > 0.05, "{}", g.bed_shear);
}

/// The ripple mechanics (issue 12) against their CPU twins: marching landings on 2.5 mm cells,
/// impact normals from the bed smoothed over 1.2 cells, the downslope roll, rebounds turned out of plane, ejecta from the
/// impact point, and a morphological acceleration M = 3 (bed + M × airborne exact).
fn ripple_mechanics_match_cpu() {
    let mut p = small(96, 64, 0.35);
    p.cell_size_m = 0.0025;
    p.dt_s = 0.005;
    p.max_particles = 32768;
    p.advanced.sand_quantum_m = 8e-6;
    p.advanced.morphological_acceleration = 3;
    // Impact normals and rolls from the bed smoothed over 1.2 cells (passes::smoothed_slope).
    p.advanced.bed_slope_width_grains = 20.0;
    let bed = rough_bed(96, 64, 3000, 25, 4);
    let steps = 2000;
    let g = gpu_run(&p, &bed, steps, 100);
    let sim = cpu_run(&p, &bed, steps as u32);
    assert_eq!(g.quanta_per_grain, 3);
    assert_conserved("ripple mechanics (bed + M × airborne)", &bed, &g);
    assert_eq!(sim.total_sand(), bed.total_sand());
    let measure = |sand: &[i32]| {
        let b = SandBed { sand_q: sand.to_vec(), ..bed.clone() };
        analysis::measure(&analysis::HeightGrid::from_bed(&b, p.cell_size_m, p.advanced.sand_quantum_m), 0.0)
    };
    let (mg, mc) = (measure(&g.sand_q), measure(&sim.bed.sand_q));
    let c = sim.counters;
    let rel = |a: f64, b: f64| (a - b).abs() / b;
    let flux = |c: &Counters| c.flux_pos_um as f64 - c.flux_neg_um as f64;
    let per_impact = |c: &Counters| c.ejections as f64 / c.impacts as f64;
    println!("    flux ratio {:.3}; ejecta/impact {:.3} vs {:.3}; rms {:.3} vs {:.3} mm; grid noise {:.3} vs {:.3}",
        flux(&g.counters) / flux(&c), per_impact(&g.counters), per_impact(&c), mg.rms_m * 1e3, mc.rms_m * 1e3, mg.grid_noise_fraction, mc.grid_noise_fraction);
    assert!(c.ejections > 10_000, "{c:?}");
    assert!(rel(flux(&g.counters), flux(&c)) < 0.10);
    assert!(rel(per_impact(&g.counters), per_impact(&c)) < 0.05);
    assert!(rel(mg.rms_m, mc.rms_m) < 0.15, "relief {} vs {}", mg.rms_m, mc.rms_m);
    assert!((mg.grid_noise_fraction - mc.grid_noise_fraction).abs() < 0.1);
}

/// Property test on the GPU: random valid scenes (grid incl. 1×N and primes, wind, grain, dt,
/// pool incl. 0 and 1, splash mode, feedback, plants) conserve sand exactly and stay finite.
fn random_valid_scenes_conserve_on_gpu() {
    for seed in 0..8u32 {
        // A seeded generator (the seed is in the failure message); the labels are only for
        // reading: draws come in call order.
        let mut draws = <rand::rngs::Xoshiro256PlusPlus as rand::SeedableRng>::seed_from_u64(seed as u64);
        let mut r = |_label: u32| rand::RngExt::random::<f64>(&mut draws);
        let (w, h) = ([1u32, 7, 31, 97][(r(0) * 4.0) as usize], [1u32, 5, 23, 61][(r(1) * 4.0) as usize]);
        let mut p = small(w, h, 0.15 + r(2) * 1.0);
        p.grain_diameter_m = 0.1e-3 + r(3) * 0.3e-3;
        p.dt_s = [1e-3, 4e-3, 2e-2][(r(4) * 3.0) as usize];
        p.wind_direction_deg = r(5) * 360.0;
        p.max_particles = [0u32, 1, 256, 8192][(r(6) * 4.0) as usize];
        p.seed = seed as u64;
        hard_inputs::draw_modes(&mut p, &mut r);
        hard_inputs::draw_laws(&mut p, &mut r);
        let plants = hard_inputs::draw_plants(&p, 3, &mut r);
        let bed = rough_bed(w, h, (r(13) * 20_000.0) as i32, 100, seed);
        let g = gpu_run_with_plants(&p, &bed, &plants, 300, 100);
        assert_conserved(&format!("random scene {seed} ({w}×{h})"), &bed, &g);
    }
}

/// Open edges (issue 13 item 4) with tiled wind feedback (item 1) against the CPU twin: the
/// same inflow (its count per step is one shared draw, so without throttling it is
/// identical), outflow and flux within the statistics, exact sand accounting, avalanches that
/// stop at the edge bit for bit.
fn open_edges_match_cpu() {
    for (dir, inflow) in [(0.0, 0.01), (213.0, 0.004), (90.0, 0.0)] {
        let mut p = small(80, 40, 0.4);
        p.max_particles = 32768;
        p.wind_direction_deg = dir;
        p.advanced.edges = Edges::Open;
        p.advanced.inflow_flux_kg_m_s = inflow;
        p.advanced.feedback_tile_m = 0.25; // 4 × 2 feedback tiles
        let bed = rough_bed(80, 40, 20_000, 100, 6);
        let steps = 1200;
        let g = gpu_run(&p, &bed, steps, 100);
        let sim = cpu_run(&p, &bed, steps as u32);
        let c = sim.counters;
        let name = format!("open edges, wind {dir}°, inflow {inflow} kg/m/s");
        assert_conserved(&name, &bed, &g);
        assert_eq!(sim.total_sand() as i64, bed.total_sand() as i64 + sim.net_inflow(), "{name}: CPU");
        let rel = |a: f64, b: f64| (a - b).abs() / b.max(1.0);
        let flux = |c: &Counters| c.flux_pos_um as f64 - c.flux_neg_um as f64;
        println!("    {name}: inflow gpu {} cpu {}; outflow {} vs {}; flux ratio {:.3}; throttled {} / {}",
            g.counters.inflow, c.inflow, g.counters.outflow, c.outflow, flux(&g.counters) / flux(&c), g.counters.throttled, c.throttled);
        assert!(c.outflow > 1000, "{name}: sand must leave: {c:?}");
        if inflow > 0.0 {
            assert!(c.inflow > 1000, "{name}: {c:?}");
            if g.counters.throttled == 0 && c.throttled == 0 {
                assert_eq!(g.counters.inflow, c.inflow, "{name}: inflow count");
            }
        } else {
            assert_eq!((g.counters.inflow, c.inflow), (0, 0));
        }
        assert!(rel(g.counters.outflow as f64, c.outflow as f64) < 0.10, "{name}: outflow");
        assert!(rel(flux(&g.counters), flux(&c)) < 0.10, "{name}: flux");
    }
    // Avalanches stop at an open edge: a pile against the x = 0 edge spreads inward only,
    // identically on both backends.
    let mut p = small(24, 8, 0.0);
    p.advanced.edges = Edges::Open;
    p.advanced.collapse_interval_steps = 1;
    p.advanced.collapse_iterations = 8;
    let mut bed = SandBed::uniform(24, 8, 1000);
    for y in 0..8 {
        bed.sand_q[y * 24] = 400_000;
    }
    let g = gpu_run(&p, &bed, 50, 50);
    let cpu = cpu_run(&p, &bed, 50);
    assert_eq!(g.sand_q, cpu.bed.sand_q, "open-edge collapse differs from CPU");
    assert!(g.sand_q[23] == 1000 && g.sand_q[1] > 1000, "sand crossed the open edge or did not move");
    assert_eq!(g.sand_q.iter().map(|&v| v as u64).sum::<u64>(), bed.total_sand());
}

fn hard_inputs_on_gpu() {
    // u* = 0: nothing moves, heights unchanged bit for bit, saltation never dispatched.
    let bed = rough_bed(32, 32, 10_000, 300, 2);
    let r = gpu_run(&small(32, 32, 0.0), &bed, 300, 100);
    assert_eq!(r.sand_q, bed.sand_q);
    assert_eq!(r.counters.particle_steps, 0);
    for (name, p, bed, steps) in [
        ("dt 1e-4", SandParams { dt_s: 1e-4, ..small(16, 16, 0.4) }, rough_bed(16, 16, 5000, 10, 1), 1000u64),
        ("dt 1 s", SandParams { dt_s: 1.0, ..small(16, 16, 0.4) }, rough_bed(16, 16, 5000, 10, 1), 100),
        ("u* 3", small(24, 24, 3.0), rough_bed(24, 24, 5000, 10, 1), 300),
        ("1xN", small(1, 64, 0.5), rough_bed(1, 64, 5000, 10, 1), 300),
        ("3x5", small(3, 5, 0.5), rough_bed(3, 5, 5000, 10, 1), 300),
        ("pool 0", SandParams { max_particles: 0, ..small(16, 16, 0.6) }, rough_bed(16, 16, 5000, 10, 1), 200),
        ("pool 1", SandParams { max_particles: 1, ..small(16, 16, 0.6) }, rough_bed(16, 16, 5000, 10, 1), 200),
    ] {
        let r = gpu_run(&p, &bed, steps, 50);
        assert_conserved(name, &bed, &r);
        if p.max_particles <= 1 {
            assert!(r.counters.throttled > 0 && r.counters.airborne() <= p.max_particles as u64, "{name}");
        }
    }
    // Reference height at or below z0: no launches.
    let mut p = small(16, 16, 0.4);
    p.advanced.reference_height_m = p.z0();
    let bed = rough_bed(16, 16, 5000, 10, 1);
    let r = gpu_run(&p, &bed, 100, 50);
    assert_eq!(r.counters.launches, 0);
    assert_eq!(r.sand_q, bed.sand_q);
    // A column 1000× taller than its neighbours avalanches without losing a quantum.
    let mut bed = SandBed::uniform(21, 21, 1000);
    bed.sand_q[220] = 1_000_000;
    let r = gpu_run(&small(21, 21, 0.4), &bed, 500, 100);
    assert_conserved("column", &bed, &r);
    assert!(r.sand_q[220] < 1_000_000);
    // Sand stripped to bedrock over half the grid.
    let mut bed = SandBed::uniform(32, 16, 0);
    for i in 0..bed.cell_count() {
        bed.bedrock_q[i] = 50_000;
        bed.sand_q[i] = if i % 32 < 16 { 3 } else { 0 };
    }
    let r = gpu_run(&small(32, 16, 0.5), &bed, 500, 100);
    assert_conserved("stripped", &bed, &r);
}

fn invalid_settings_are_refused_without_panic() {
    let mut app = headless::build_app(&HeadlessOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    let mut p = small(8, 8, 0.3);
    p.grain_diameter_m = f64::NAN;
    match headless::start(&mut app, SandField { params: p, initial_bed: SandBed::uniform(8, 8, 10) }) {
        SandStatus::Invalid(e) => assert_eq!(e.field, "grain_diameter_m"),
        s => panic!("expected Invalid, got {s:?}"),
    }
    // Wrong grid size for the bed.
    match headless::start(&mut app, SandField { params: small(8, 8, 0.3), initial_bed: SandBed::uniform(4, 4, 10) }) {
        SandStatus::Invalid(e) => assert_eq!(e.field, "terrain"),
        s => panic!("expected Invalid, got {s:?}"),
    }
    // A grid the model accepts but the adapter's textures cannot hold (20 000 × 1 cells; the
    // render field is one texel per cell): refused naming the grid, not a fatal wgpu error.
    let max_dim = app.world().resource::<bevy::render::renderer::RenderDevice>().limits().max_texture_dimension_2d;
    let wide = max_dim.max(16_384) + 3_616;
    match headless::start(&mut app, SandField { params: small(wide, 1, 0.3), initial_bed: SandBed::uniform(wide, 1, 10) }) {
        SandStatus::Invalid(e) => {
            assert_eq!(e.field, "grid");
            println!("    {wide}×1 refused: {}", e.message);
        }
        s => panic!("expected Invalid, got {s:?}"),
    }
    // The app keeps running, and a valid field then starts and steps.
    headless::frame(&mut app);
    assert!(matches!(headless::start(&mut app, SandField { params: small(8, 8, 0.3), initial_bed: SandBed::uniform(8, 8, 10) }), SandStatus::Running { .. }));
    headless::run_steps(&mut app, 10, |_| {}).unwrap();
}

fn plant(kind: PlantKind, x: f64, y: f64, h: f64, b: f64, porosity: f64) -> PlantSpec {
    PlantSpec { kind, position_m: (x, y), height_m: h, breadth_m: b, porosity, drag_coefficient: None }
}

/// Plants on the GPU: exact conservation (also for plants straddling the periodic corner and
/// overlapping), trunk cells never erode, and the plant interactions agree with the CPU twin
/// statistically (same tolerance argument as for bare saltation; the plant events number a few
/// hundred, so their Poisson noise alone is 5–10 %: 20 %).
fn vegetation_matches_cpu_and_conserves() {
    // The periodic field repeats its plants: this cover (λ = Σ b h / A = 0.050) leaves the
    // sand R_t = 0.56 of u*, so u* = 0.6 m/s keeps u* R_t (0.34 m/s) above the threshold
    // (0.178 m/s); the trunks are 0.1 m tall, so their images 1.92 m upwind (19 h) do not
    // shelter them from the grains.
    let mut p = SandParams { width: 96, height: 48, cell_size_m: 0.02, friction_velocity_m_s: 0.6, max_particles: 32768, ..Default::default() };
    p.advanced.collapse_interval_steps = 5;
    // Calibrated mode: with the literature splash and feedback this dense cover nearly stops
    // transport, leaving too few plant events to compare.
    p.advanced.splash = params::SplashModel::Paper;
    p.advanced.wind_feedback = false;
    let plants = vec![
        plant(PlantKind::Porous, 0.5, 0.48, 0.2, 0.2, 0.5),
        plant(PlantKind::Trunk, 1.3, 0.48, 0.1, 0.2, 0.0),
        plant(PlantKind::Porous, 0.0, 0.0, 0.15, 0.15, 0.3),
        plant(PlantKind::Trunk, 1.31, 0.5, 0.1, 0.1, 0.0),
    ];
    let bed = rough_bed(96, 48, 40_000, 200, 6);
    let steps = 1500;
    let g = gpu_run_with_plants(&p, &bed, &plants, steps, 100);
    let mut cpu = CpuSimulation::new(&p, bed.clone()).unwrap();
    cpu.set_plants(&plants).unwrap();
    cpu.run_steps(steps as u32);
    let c = cpu.counters;
    assert_conserved("vegetation", &bed, &g);
    let field = cpu.vegetation.as_ref().unwrap();
    for i in 0..bed.cell_count() {
        if field.is_trunk(i) {
            assert!(g.sand_q[i] >= bed.sand_q[i], "trunk cell {i} eroded on the GPU");
        }
    }
    let rel = |a: u64, b: u64| (a as f64 - b as f64).abs() / b as f64;
    println!("    launches gpu {} cpu {}; trunk hits {} vs {}; canopy traps {} vs {}",
        g.counters.launches, c.launches, g.counters.plant_collisions, c.plant_collisions, g.counters.plant_traps, c.plant_traps);
    assert!(c.plant_collisions > 100 && c.plant_traps > 100, "{c:?}");
    assert!(rel(g.counters.launches, c.launches) < 0.05);
    assert!(rel(g.counters.plant_collisions, c.plant_collisions) < 0.20);
    assert!(rel(g.counters.plant_traps, c.plant_traps) < 0.20);
    // An inert plant (zero height) changes nothing, bit for bit.
    let q = small(32, 32, 0.4);
    let bed = rough_bed(32, 32, 10_000, 100, 2);
    let a = gpu_run(&q, &bed, 200, 50);
    let b = gpu_run_with_plants(&q, &bed, &[plant(PlantKind::Porous, 0.1, 0.1, 0.0, 0.2, 0.5)], 200, 50);
    assert_eq!(a.sand_q, b.sand_q);
    assert_eq!(a.counters, b.counters);
}

/// Live plants: adding, moving and removing a `Plant` entity re-bakes the field for the next
/// frame, and nothing is re-baked while no plant changes.
fn plants_update_live_and_only_on_change() {
    use bevy_aeolian::plugin::{Plant, SandVegetation};
    let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: 50, log: false, ..Default::default() }).unwrap_or_else(|e| panic!("{e}"));
    let p = SandParams { width: 64, height: 32, cell_size_m: 0.02, friction_velocity_m_s: 0.45, max_particles: 16384, ..Default::default() };
    assert!(matches!(headless::start(&mut app, SandField { params: p, initial_bed: rough_bed(64, 32, 30_000, 100, 4) }), SandStatus::Running { .. }));
    let generation = |app: &bevy::app::App| headless::field_component::<SandVegetation>(&app).expect("a sand field").generation;
    let g0 = generation(&app);
    headless::run_steps(&mut app, 200, |_| {}).unwrap();
    assert_eq!(generation(&app), g0, "re-baked with no plant change");
    let (plant, at) = Plant::from_spec(&plant(PlantKind::Trunk, 0.6, 0.32, 0.5, 0.2, 0.0));
    let e = app.world_mut().spawn((plant, at)).id();
    headless::frame(&mut app);
    assert_eq!(generation(&app), g0 + 1);
    // The simulation's plants are baked on the GPU this frame; the main world's copy lands
    // from its worker thread.
    assert_eq!(headless::gpu_vegetation(&app).expect("an engine").2.len(), 1, "the kernels do not see the new trunk");
    bevy_aeolian::cpu_wind_bake::finish_cpu_bakes(app.world_mut());
    assert!(headless::field_component::<SandVegetation>(&app).expect("a sand field").field.is_some());
    headless::run_steps(&mut app, 400, |_| {}).unwrap();
    let hits = headless::stats(&app).stats.counters.plant_collisions;
    assert!(hits > 0, "the new trunk is never hit");
    app.world_mut().entity_mut(e).get_mut::<bevy::prelude::Transform>().unwrap().translation.x = 1.0;
    headless::frame(&mut app);
    assert_eq!(generation(&app), g0 + 2, "a moved plant must re-bake");
    app.world_mut().despawn(e);
    headless::frame(&mut app);
    assert_eq!(generation(&app), g0 + 3);
    assert!(headless::gpu_vegetation(&app).expect("an engine").2.is_empty(), "the kernels still see the removed trunk");
    bevy_aeolian::cpu_wind_bake::finish_cpu_bakes(app.world_mut());
    assert!(headless::field_component::<SandVegetation>(&app).expect("a sand field").field.is_none());
    headless::run_steps(&mut app, 5, |_| {}).unwrap();
    let before = headless::stats(&app).stats.counters.plant_collisions;
    headless::run_steps(&mut app, 300, |_| {}).unwrap();
    assert_eq!(headless::stats(&app).stats.counters.plant_collisions, before, "removed trunk still hit");
}

/// The counter-based RNG and the entrainment pass are identical in WGSL and Rust: after one
/// step (launched grains are still rising, none has landed) the GPU and CPU beds agree cell for
/// cell, i.e. exactly the same cells launched the same number of grains.
fn rng_and_entrainment_match_cpu_exactly() {
    let mut p = small(64, 64, 0.5);
    p.max_particles = 65536;
    // Many launches in one step: long dt, small quanta (p per cell ∝ dt / quantum).
    p.dt_s = 0.02;
    p.advanced.sand_quantum_m = 1e-8;
    let bed = rough_bed(64, 64, 10_000, 50, 3);
    let g = gpu_run(&p, &bed, 1, 1);
    let c = cpu_run(&p, &bed, 1);
    assert!(c.counters.launches > 200, "{:?}", c.counters);
    assert_eq!(g.counters.launches, c.counters.launches);
    assert_eq!(g.counters.deposits, 0);
    assert_eq!(g.sand_q, c.bed.sand_q, "GPU and CPU launched from different cells");
    println!("    {} launches from identical cells", c.counters.launches);
    // A whole launch per cell and step and more (hard inputs: entrain's loop over every cell,
    // compiled only into the pipelines of such fields, gpu::Modes LAUNCH_FULL).
    p.advanced.sand_quantum_m = 1e-9;
    p.dt_s = 0.05;
    let bed = rough_bed(64, 64, 1_000_000, 50, 3);
    let g = gpu_run(&p, &bed, 1, 1);
    let c = cpu_run(&p, &bed, 1);
    assert!(c.setup.kernel.launch_prob >= 1.0 && c.counters.launches > bed.cell_count() as u64, "launch_prob {}, {:?}", c.setup.kernel.launch_prob, c.counters);
    assert_eq!(g.counters.launches, c.counters.launches);
    assert_eq!(g.sand_q, c.bed.sand_q, "GPU and CPU launched from different cells (a launch per cell and more)");
    println!("    launch_prob {:.2}: {} launches from identical cells", c.setup.kernel.launch_prob, c.counters.launches);
}

/// Runs a real-time clock (cap `cap` steps per frame) for `wall_s` seconds of manual virtual
/// time at `fps` frames per second; returns (GPU steps, dropped steps, Time<Sand> elapsed s).
fn real_time_steps(fps: f64, wall_s: f64, cap: u32, pause_midway: bool) -> (u64, u64, f64) {
    use bevy::prelude::*;
    use bevy::time::TimeUpdateStrategy;
    use bevy_aeolian::plugin::{Sand, SandClock};
    let mut app = headless::build_app(&HeadlessOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    let p = small(32, 32, 0.4);
    assert!(matches!(headless::start(&mut app, SandField { params: p, initial_bed: SandBed::uniform(32, 32, 20_000) }), SandStatus::Running { .. }));
    app.insert_resource(TimeUpdateStrategy::ManualDuration(std::time::Duration::from_secs_f64(1.0 / fps)));
    app.insert_resource(SandClock::real_time(cap, None));
    let frames = (wall_s * fps).round() as u32;
    for f in 0..frames {
        if pause_midway && f == frames / 2 {
            app.world_mut().resource_mut::<Time<Virtual>>().pause();
        }
        headless::frame(&mut app);
    }
    app.world_mut().resource_mut::<SandClock>().paused = true;
    for _ in 0..4 {
        headless::frame(&mut app);
    }
    let st = headless::stats(&app);
    let elapsed = app.world().resource::<Time<Sand>>().elapsed_secs_f64();
    assert_eq!(app.world().resource::<Time<Sand>>().context().steps, st.stats.gpu_step as u64, "Time<Sand> and the GPU disagree");
    (st.stats.gpu_step as u64, app.world().resource::<SandClock>().dropped_steps, elapsed)
}

/// Steps come from time, not frames: at 30 and 144 frames per second the same wall time runs
/// the same steps (±1), the backlog over the cap is dropped and counted, and pausing virtual
/// time pauses the sand.
fn clock_follows_time_at_any_frame_rate() {
    let dt = SandParams::default().dt_s;
    let wall = 2.0;
    let want = (wall / dt).round() as i64;
    let (a, da, ea) = real_time_steps(30.0, wall, 100, false);
    let (b, db, _) = real_time_steps(144.0, wall, 100, false);
    println!("    {wall} s of virtual time: {a} steps at 30 fps, {b} at 144 fps (want {want}); Time<Sand> {ea:.3} s");
    assert!((a as i64 - want).abs() <= 1 && (b as i64 - want).abs() <= 1, "{a} / {b} steps, want {want}");
    assert!((a as i64 - b as i64).abs() <= 1);
    assert_eq!((da, db), (0, 0), "nothing should be dropped under the cap");
    assert!((ea - a as f64 * dt).abs() < 1e-9);
    // Cap 2 steps per frame at 30 fps: 60 frames × 2 steps run, the rest dropped and counted.
    let (c, dc, _) = real_time_steps(30.0, wall, 2, false);
    assert_eq!(c, 120);
    assert!((c + dc) as i64 - want >= -1 && (c + dc) as i64 - want <= 1, "run {c} + dropped {dc} vs {want}");
    // Virtual time paused halfway: half the steps.
    let (h, _, _) = real_time_steps(30.0, wall, 100, true);
    assert!((h as i64 - want / 2).abs() <= 1, "{h} steps with virtual time paused halfway, want {}", want / 2);
}

fn main() {
    let tests: [(&str, fn()); 47] = [
        ("wind_bake_matches_the_cpu_twin", wind_bake::wind_bake_matches_the_cpu_twin),
        ("gpu_rebakes_equal_a_fresh_gpu_bake", wind_bake::gpu_rebakes_equal_a_fresh_gpu_bake),
        ("plugin_simulates_on_the_gpu_bake", wind_bake::plugin_simulates_on_the_gpu_bake),
        ("a_cover_that_shuts_every_cell_runs_its_field_idle", wind_bake::a_cover_that_shuts_every_cell_runs_its_field_idle),
        ("timed_bakes_equal_untimed_ones", wind_bake::timed_bakes_equal_untimed_ones),
        ("plants_round_trip_through_a_dynamic_world", editor::plants_round_trip_through_a_dynamic_world),
        ("scatter_and_pick_on_a_moved_field", editor::scatter_and_pick_on_a_moved_field),
        ("embedded_scene_assets_start_fields", fields::embedded_scene_assets_start_fields),
        ("sand_edits_conserve_and_match_cpu", fields::sand_edits_conserve_and_match_cpu),
        ("sand_query_matches_the_bed", fields::sand_query_matches_the_bed),
        ("fields_are_entities_with_transforms", fields::fields_are_entities_with_transforms),
        ("ripple_mechanics_match_cpu", ripple_mechanics_match_cpu),
        ("clock_follows_time_at_any_frame_rate", clock_follows_time_at_any_frame_rate),
        ("live_retune_keeps_the_field", editor::live_retune_keeps_the_field),
        ("regrouping_entrainment_strands_no_ejecta", editor::regrouping_entrainment_strands_no_ejecta),
        ("placement_lands_on_the_displaced_bump", editor::placement_lands_on_the_displaced_bump),
        ("save_load_round_trip_is_exact", editor::save_load_round_trip_is_exact),
        ("plant_edit_and_undo_restore_the_wind_field", editor::plant_edit_and_undo_restore_the_wind_field),
        ("sculpt_strokes_keep_the_sand_balance", editor::sculpt_strokes_keep_the_sand_balance),
        ("sculpted_pile_avalanches_on_a_still_field", editor::sculpted_pile_avalanches_on_a_still_field),
        ("a_moved_trunk_frees_its_sand_on_a_still_field", editor::a_moved_trunk_frees_its_sand_on_a_still_field),
        ("terrain_displacement_matches_heights", render::terrain_displacement_matches_heights),
        ("a_quiet_field_draws_later_edits_and_their_avalanche", render::a_quiet_field_draws_later_edits_and_their_avalanche),
        ("lit_terrain_and_streaks_render", render::lit_terrain_and_streaks_render),
        ("sky_light_and_shading_relief", render::sky_light_and_shading_relief),
        ("streak_light_is_resolution_independent", render::streak_light_is_resolution_independent),
        ("self_shadow_matches_the_cpu_horizon", render::self_shadow_matches_the_cpu_horizon),
        ("glints_sparkle_hold_still_and_follow_the_half_vector", render::glints_sparkle_hold_still_and_follow_the_half_vector),
        ("distant_normals_are_prefiltered", render::distant_normals_are_prefiltered),
        ("fresh_deposits_read_lighter_than_eroding_sand", render::fresh_deposits_read_lighter_than_eroding_sand),
        ("saltation_haze_follows_the_grains_in_flight", render::saltation_haze_follows_the_grains_in_flight),
        ("terrain_level_of_detail_keeps_the_picture", render::terrain_level_of_detail_keeps_the_picture),
        ("terrain_level_of_detail_follows_edits", render::terrain_level_of_detail_follows_edits),
        ("random_valid_scenes_conserve_on_gpu", random_valid_scenes_conserve_on_gpu),
        ("literature_splash_and_feedback_match_cpu", literature_splash_and_feedback_match_cpu),
        ("rng_and_entrainment_match_cpu_exactly", rng_and_entrainment_match_cpu_exactly),
        ("plants_update_live_and_only_on_change", plants_update_live_and_only_on_change),
        ("vegetation_matches_cpu_and_conserves", vegetation_matches_cpu_and_conserves),
        ("collapse_matches_cpu_bit_for_bit", collapse_matches_cpu_bit_for_bit),
        ("planar_ramp_relaxes_on_gpu", planar_ramp_relaxes_on_gpu),
        ("sand_conserved_over_1000_steps_with_and_without_collapse", sand_conserved_over_1000_steps_with_and_without_collapse),
        ("same_seed_same_heights_other_seed_differs", same_seed_same_heights_other_seed_differs),
        ("march_shortcut_changes_nothing", march_shortcut_changes_nothing),
        ("saltation_statistics_match_cpu", saltation_statistics_match_cpu),
        ("hard_inputs_on_gpu", hard_inputs_on_gpu),
        ("invalid_settings_are_refused_without_panic", invalid_settings_are_refused_without_panic),
        ("open_edges_match_cpu", open_edges_match_cpu),
    ];
    let filter: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    let (mut passed, mut failed) = (0, 0);
    for (name, f) in tests {
        if !filter.is_empty() && !filter.iter().any(|x| name.contains(x.as_str())) {
            continue;
        }
        let t = Instant::now();
        println!("test {name} ...");
        match std::panic::catch_unwind(f) {
            Ok(()) => {
                passed += 1;
                println!("test {name} ... ok ({:.1} s)", t.elapsed().as_secs_f64());
            }
            Err(_) => {
                failed += 1;
                println!("test {name} ... FAILED");
            }
        }
    }
    println!("\ngpu: {passed} passed, {failed} failed");
    if failed > 0 {
        std::process::exit(1);
    }
}
