//! Model tests: conservation, determinism, avalanche physics, hard inputs, bad inputs.
//! Everything here runs on the CPU backend in seconds.

use aeolian_model::passes::{self, Particle};
use aeolian_model::*;
use std::path::{Path, PathBuf};

mod bed_contact;
mod hard_cases;
mod local_feedback;
mod open_edges;
mod ripples;
mod time_lapse;
mod validation;

fn small(w: u32, h: u32, u_star: f64) -> SandParams {
    SandParams { width: w, height: h, friction_velocity_m_s: u_star, max_particles: 4096, ..Default::default() }
}

fn flat_bed(w: u32, h: u32, depth_q: i32, seed: u32) -> SandBed {
    let mut b = SandBed::uniform(w, h, depth_q);
    for (i, s) in b.sand_q.iter_mut().enumerate() {
        *s += (rng::hash4(seed, i as u32, 0, 0) % 200) as i32;
    }
    b
}

fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scenes")
}

fn run_and_check(p: &SandParams, bed: SandBed, steps: u32) -> CpuSimulation {
    let mut sim = CpuSimulation::new(p, bed).expect("valid");
    let total = sim.total_sand();
    for _ in 0..steps.div_ceil(100) {
        sim.run_steps(100);
        assert_eq!(sim.total_sand(), total, "sand not conserved at step {}", sim.step);
    }
    assert_eq!(sim.nonfinite_now(), 0);
    assert!(sim.bed.sand_q.iter().all(|&s| s >= 0), "negative sand");
    sim
}

#[test]
fn sand_is_conserved_exactly_over_1000_steps_with_and_without_collapse() {
    for (interval, iters) in [(1, 1), (1, 0), (10, 3)] {
        let mut p = small(64, 48, 0.35);
        p.advanced.collapse_interval_steps = interval;
        p.advanced.collapse_iterations = iters;
        let sim = run_and_check(&p, flat_bed(64, 48, 20_000, 3), 1000);
        assert!(sim.counters.launches > 1000, "the scene must actually move sand: {:?}", sim.counters);
        assert!(sim.counters.deposits > 500);
    }
}

#[test]
fn same_seed_is_bit_identical_and_other_seed_differs() {
    let p = small(40, 40, 0.4);
    let a = run_and_check(&p, flat_bed(40, 40, 20_000, 1), 400);
    let b = run_and_check(&p, flat_bed(40, 40, 20_000, 1), 400);
    assert_eq!(a.bed, b.bed);
    assert_eq!(a.particles, b.particles);
    assert_eq!(a.counters, b.counters);
    let mut p2 = p.clone();
    p2.seed = 2;
    let c = run_and_check(&p2, flat_bed(40, 40, 20_000, 1), 400);
    assert_ne!(a.bed.sand_q, c.bed.sand_q);
}

#[test]
fn no_wind_means_nothing_moves() {
    let p = small(32, 32, 0.0);
    let bed = flat_bed(32, 32, 10_000, 5);
    let sim = run_and_check(&p, bed.clone(), 1000);
    assert_eq!(sim.bed, bed, "heights changed with u* = 0");
    assert_eq!(sim.counters.launches, 0);
    assert_eq!(sim.counters.particle_steps, 0);
    // Below threshold too (Bagnold u*t = 0.178 for 0.15 mm).
    let sim = run_and_check(&small(32, 32, 0.17), bed.clone(), 500);
    assert_eq!(sim.bed, bed);
}

/// A planar ramp steeper than the angle of repose must relax to it (REFERENCE item 8a).
#[test]
fn over_steep_planar_ramp_relaxes_to_repose_angle() {
    let mut p = small(48, 6, 0.0);
    p.repose_angle_deg = 33.5;
    let dx = p.cell_size_m;
    let q = p.advanced.sand_quantum_m;
    let mut bed = SandBed::uniform(48, 6, 0);
    for i in 0..bed.cell_count() {
        let x = (i % 48) as f64;
        bed.sand_q[i] = (10_000.0 + x * dx / q) as i32; // 45°
    }
    let mut sim = CpuSimulation::new(&p, bed).unwrap();
    let total = sim.total_sand();
    assert!(sim.bed.max_slope_deg(dx, q) > 44.0);
    let mut prev_energy = f64::MAX;
    let mut iterations = 0;
    while iterations < 200_000 {
        let moved = sim.relax(200);
        iterations += 200;
        // Potential energy Σ h² never rises: relaxation without oscillation.
        let e: f64 = sim.bed.sand_q.iter().map(|&s| (s as f64).powi(2)).sum();
        assert!(e <= prev_energy, "energy rose");
        prev_energy = e;
        assert!(sim.bed.sand_q.iter().all(|&s| s >= 0));
        assert_eq!(sim.total_sand(), total);
        if moved < 200 {
            break;
        }
    }
    let slope = sim.bed.max_slope_deg(dx, q);
    // Tolerance: edges stop moving once their excess is under DEN/W quanta (14 axis, 20 diagonal),
    // i.e. 20 µm over 1.41 cm = 0.08°.
    assert!(slope <= 33.5 + 0.1, "max slope {slope}° after {iterations} iterations");
    assert!(slope > 30.0, "ramp flattened too far: {slope}°");
}

#[test]
fn collapse_is_conservative_and_nonnegative_on_random_terrain() {
    let p = small(37, 23, 0.0);
    let mut bed = SandBed::uniform(37, 23, 0);
    for i in 0..bed.cell_count() {
        bed.sand_q[i] = (rng::hash4(9, i as u32, 1, 2) % 40_000) as i32;
        bed.bedrock_q[i] = (rng::hash4(9, i as u32, 3, 4) % 20_000) as i32;
    }
    let mut sim = CpuSimulation::new(&p, bed).unwrap();
    let total = sim.total_sand();
    sim.relax(5000);
    assert_eq!(sim.total_sand(), total);
    assert!(sim.bed.sand_q.iter().all(|&s| s >= 0));
}

/// The collapse pass walks rows in chunks (column and row counted, neighbours wrapped by
/// compares); it must give exactly the per-cell rule `collapse_delta` (the WGSL body's twin)
/// on a grid whose rows do not fill the chunks evenly, periodic and open.
#[test]
fn collapse_pass_equals_the_per_cell_rule() {
    for edges in [Edges::Periodic, Edges::Open] {
        let mut p = small(37, 300, 0.0);
        p.advanced.edges = edges;
        let mut bed = SandBed::uniform(37, 300, 0);
        for i in 0..bed.cell_count() {
            bed.sand_q[i] = (rng::hash4(11, i as u32, 1, 2) % 40_000) as i32;
            bed.bedrock_q[i] = (rng::hash4(11, i as u32, 3, 4) % 20_000) as i32;
        }
        let sim = CpuSimulation::new(&p, bed.clone()).unwrap();
        let k = *sim.kernel();
        let expected: Vec<i32> = (0..bed.cell_count()).map(|i| bed.sand_q[i] + passes::collapse_delta(&k, &bed, None, i)).collect();
        let mut walked = bed.clone();
        let moved = passes::collapse(&k, &mut walked, None, &mut Vec::new());
        assert!(moved > 0, "{edges:?}: the test bed must collapse");
        assert_eq!(walked.sand_q, expected, "{edges:?}: the collapse pass differs from the per-cell rule");
    }
}

#[test]
fn hard_inputs_stay_finite_and_exact() {
    // dt from 1e-4 to 1 s, all integrators.
    for dt in [1e-4, 1e-2, 1.0] {
        for integ in [Integrator::Exponential, Integrator::ExplicitEuler, Integrator::Rk4] {
            let mut p = small(16, 16, 0.4);
            p.dt_s = dt;
            p.advanced.integrator = integ;
            run_and_check(&p, flat_bed(16, 16, 5000, 2), if dt < 1e-3 { 1000 } else { 200 });
        }
    }
    // u* = 3 m/s.
    let s = run_and_check(&small(24, 24, 3.0), flat_bed(24, 24, 5000, 2), 300);
    assert!(s.counters.launches > 0);
    // Reference height at or below z0: no launch speed, nothing can leave the bed.
    let mut p = small(16, 16, 0.4);
    p.advanced.reference_height_m = p.z0() * 0.5;
    let s = run_and_check(&p, flat_bed(16, 16, 5000, 2), 200);
    assert_eq!(s.counters.launches, 0);
    // One column 1000× taller than its neighbours.
    let mut bed = SandBed::uniform(21, 21, 1000);
    bed.sand_q[10 * 21 + 10] = 1_000_000;
    let s = run_and_check(&small(21, 21, 0.4), bed, 500);
    assert!(s.bed.sand_q[10 * 21 + 10] < 1_000_000, "the column must avalanche");
    // Sand depleted down to bedrock: half the grid bare.
    let mut bed = SandBed::uniform(32, 16, 0);
    for i in 0..bed.cell_count() {
        if i % 32 < 16 {
            bed.sand_q[i] = 3;
        }
        bed.bedrock_q[i] = 50_000;
    }
    let s = run_and_check(&small(32, 16, 0.5), bed, 1000);
    assert!(s.bed.sand_q.iter().all(|&v| v >= 0));
    // Pool exhausted every step, and pools of 0 and 1.
    for cap in [0u32, 1, 8] {
        let mut p = small(32, 32, 0.6);
        p.max_particles = cap;
        let s = run_and_check(&p, flat_bed(32, 32, 5000, 2), 300);
        assert!(s.counters.throttled > 0, "pool {cap} should throttle");
        assert!(s.counters.airborne() <= cap as u64);
    }
    // 1×N, N×1, 1×1, 3×5 grids.
    for (w, h) in [(1, 64), (64, 1), (1, 1), (3, 5)] {
        run_and_check(&small(w, h, 0.5), flat_bed(w, h, 5000, 2), 500);
    }
}

#[test]
fn invalid_settings_name_the_field() {
    let cases: Vec<(Box<dyn Fn(&mut SandParams)>, &str)> = vec![
        (Box::new(|p| p.grain_diameter_m = f64::NAN), "grain_diameter_m"),
        (Box::new(|p| p.grain_diameter_m = -1e-4), "grain_diameter_m"),
        (Box::new(|p| p.cell_size_m = 0.0), "cell_size_m"),
        (Box::new(|p| p.width = 0), "grid"),
        (Box::new(|p| p.friction_velocity_m_s = f64::INFINITY), "friction_velocity_m_s"),
        (Box::new(|p| p.dt_s = -1.0), "dt_s"),
        (Box::new(|p| p.advanced.materials.bed_porosity = 1.5), "advanced.materials.bed_porosity"),
        (Box::new(|p| p.roughness_length_m = Some(0.0)), "roughness_length_m"),
    ];
    for (f, field) in cases {
        let mut p = SandParams::default();
        f(&mut p);
        let e = p.validate().expect_err(field);
        assert_eq!(e.field, field, "{e}");
        assert!(CpuSimulation::new(&p, SandBed::uniform(p.width.max(1), p.height, 10)).is_err());
    }
    // Wrong bed size.
    let p = SandParams::default();
    let e = CpuSimulation::new(&p, SandBed::uniform(3, 3, 1)).err().unwrap();
    assert_eq!(e.field, "terrain");
}

/// Every shipped scene file (`assets/scenes/*.ron`), sorted by path.
fn shipped_scenes() -> Vec<PathBuf> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(scenes_dir()).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|e| e == "ron")).collect();
    paths.sort();
    paths
}

#[test]
fn shipped_scenes_parse_and_build() {
    let paths = shipped_scenes();
    for path in &paths {
        let scene = Scene::load(path).unwrap_or_else(|e| panic!("{e}"));
        let bed = scene.build_bed(path.parent().unwrap()).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        RunSetup::new(&scene.params(), &bed).unwrap();
    }
    assert!(paths.len() >= 2);
}

#[test]
fn bad_scenes_say_what_is_wrong() {
    let good = std::fs::read_to_string(scenes_dir().join("demo1_ripples.ron")).unwrap();
    let o = Path::new("x.ron");
    let typo = good.replace("cell_size_m", "cell_size");
    let e = Scene::from_ron(&typo, o).unwrap_err().to_string();
    assert!(e.contains("cell_size"), "{e}");
    let nan = good.replace("dt_s: 0.005", "dt_s: NaN");
    assert_ne!(nan, good);
    let e = Scene::from_ron(&nan, o).unwrap().validate().unwrap_err().to_string();
    assert!(e.contains("dt_s"), "{e}");
    let inf = good.replace("bedrock_depth_m: 0.02", "bedrock_depth_m: inf");
    let e = Scene::from_ron(&inf, o).unwrap().validate().unwrap_err().to_string();
    assert!(e.contains("bedrock_depth_m"), "{e}");
    // Heightmap of the wrong size.
    let dir = std::env::temp_dir().join(format!("aeolian-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    scene::write_png16(&dir.join("hm.png"), 10, 10, &[1000; 100]).unwrap();
    let hm = good.replace("Flat(perturbation_m: 0.0002)", "Heightmap(path: \"hm.png\", height_range_m: 0.01)");
    let e = Scene::from_ron(&hm, o).unwrap().build_bed(&dir).unwrap_err().to_string();
    assert!(e.contains("terrain.path") && e.contains("10×10"), "{e}");
    // The right size round-trips through the heightmap.
    let small_scene = hm.replace("grid: (256, 256)", "grid: (10, 10)");
    let sc = Scene::from_ron(&small_scene, o).unwrap();
    let bed = sc.build_bed(&dir).unwrap();
    let depth_q = (sc.bedrock_depth_m / sc.advanced.sand_quantum_m).round() as i32;
    assert!(bed.sand_q.iter().all(|&s| s == depth_q), "uniform PNG → flat bed at bedrock depth ({depth_q} quanta)");
}

#[test]
fn scene_round_trips_through_ron() {
    let scene = Scene::load(&scenes_dir().join("demo2_strong_wind.ron")).unwrap();
    let again = Scene::from_ron(&scene.to_ron(), Path::new("x")).unwrap();
    assert_eq!(scene, again);
}

/// On a flat bed the calibrated launch rate must reproduce the flux law it targets (the
/// calibrated mode: paper splash, no wind feedback).
#[test]
fn steady_flux_matches_the_flux_law() {
    for law in [FluxLaw::Bagnold, FluxLaw::Kok2012] {
        let mut p = small(96, 32, 0.35);
        p.max_particles = 65536;
        p.advanced.flux_law = law;
        p.advanced.splash = params::SplashModel::Paper;
        p.advanced.wind_feedback = false;
        let mut sim = CpuSimulation::new(&p, flat_bed(96, 32, 50_000, 4)).unwrap();
        sim.run_steps(750); // 3 s spin-up
        let c0 = sim.counters;
        sim.run_steps(1250); // 5 s average
        let q = scene::mean_flux(&p, sim.counters.flux_pos_um - c0.flux_pos_um, sim.counters.flux_neg_um - c0.flux_neg_um, 5.0);
        let target = sim.setup.calibration.target_flux_kg_m_s;
        // 15 %: Monte-Carlo noise of the 256-chain calibration plus the bed's own roughness.
        assert!((q / target - 1.0).abs() < 0.15, "{law:?}: flux {q} vs law {target}");
    }
}

#[test]
fn splash_rebound_and_rest_follow_the_impact_rules() {
    let p = small(8, 8, 0.4);
    let sim = CpuSimulation::new(&p, SandBed::uniform(8, 8, 100)).unwrap();
    let k = *sim.kernel();
    let n = [0.0, 0.0, 1.0];
    // Slow impact: rests.
    assert_eq!(passes::paper_impact(&k, [0.01, 0.0, -0.02], n, 1, 0, true), passes::Impact::Rest);
    // Fast impact: rebound or splash, never faster than it came in, and leaves upward.
    let mut splashes = 0;
    for key in 0..2000 {
        let v = [3.0f32, 0.0, -0.5];
        match passes::paper_impact(&k, v, n, key, 7, true) {
            passes::Impact::Rebound(o) | passes::Impact::Splash(o) => {
                assert!(kernel::length(o) <= kernel::length(v));
                assert!(o[2] > 0.0);
                if matches!(passes::paper_impact(&k, v, n, key, 7, true), passes::Impact::Splash(_)) {
                    splashes += 1;
                }
            }
            other => panic!("{other:?}"),
        }
        // No sand in the cell: never a splash.
        assert!(!matches!(passes::paper_impact(&k, v, n, key, 7, false), passes::Impact::Splash(_)));
    }
    // P(rebound) = 0.96 (1 − e^{−3.04}) = 0.914, so about 8.6 % splash (171 of 2000, σ ≈ 13).
    assert!((130..215).contains(&splashes), "{splashes}");
    let _ = Particle::default();
}

fn plant(kind: PlantKind, x: f64, y: f64, h: f64, b: f64, porosity: f64) -> PlantSpec {
    PlantSpec { kind, position_m: (x, y), height_m: h, breadth_m: b, porosity, drag_coefficient: None }
}

fn veg_params() -> SandParams {
    let mut p = SandParams { width: 128, height: 64, cell_size_m: 0.02, friction_velocity_m_s: 0.4, max_particles: 65536, ..Default::default() };
    p.advanced.collapse_interval_steps = 5;
    p
}

/// A vegetation test field: `veg_params()`, a flat bed from `seed`, and `plants` installed.
fn plant_sim(seed: u32, plants: &[PlantSpec]) -> (SandParams, SandBed, CpuSimulation) {
    let p = veg_params();
    let bed = flat_bed(128, 64, 50_000, seed);
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.set_plants(plants).unwrap();
    (p, bed, sim)
}

/// Mean sand change (quanta) over cells whose centres satisfy `sel`.
fn mean_change(p: &SandParams, before: &SandBed, after: &SandBed, sel: impl Fn(f64, f64) -> bool) -> f64 {
    let (mut sum, mut n) = (0.0, 0);
    for i in 0..before.cell_count() {
        let x = ((i % p.width as usize) as f64 + 0.5) * p.cell_size_m;
        let y = ((i / p.width as usize) as f64 + 0.5) * p.cell_size_m;
        if sel(x, y) {
            sum += (after.sand_q[i] - before.sand_q[i]) as f64;
            n += 1;
        }
    }
    assert!(n > 0);
    sum / n as f64
}

#[test]
fn no_plants_is_bit_identical_to_no_vegetation() {
    let p = small(40, 40, 0.4);
    let a = run_and_check(&p, flat_bed(40, 40, 20_000, 1), 300);
    let mut b = CpuSimulation::new(&p, flat_bed(40, 40, 20_000, 1)).unwrap();
    b.set_plants(&[]).unwrap();
    b.set_plants(&[plant(PlantKind::Porous, 0.1, 0.1, 0.0, 0.2, 0.5)]).unwrap(); // zero height: inert
    assert!(b.vegetation.is_none());
    b.run_steps(300);
    assert_eq!(a.bed, b.bed);
    assert_eq!(a.counters, b.counters);
}

/// Runs a 64² flat bed (seed `seed`) with `plants` for `spin` steps, then `steps` more, and
/// returns the airborne grain-steps and the net downwind displacement (µm) of the second
/// window, with the sand checked exactly conserved.
fn measured_window(p: &SandParams, seed: u32, plants: &[PlantSpec], spin: u32, steps: u32) -> (f64, f64) {
    let bed = flat_bed(64, 64, 2_500, seed);
    let mut sim = CpuSimulation::new(p, bed.clone()).unwrap();
    sim.set_plants(plants).unwrap();
    sim.run_steps(spin);
    let c0 = sim.counters;
    sim.run_steps(steps);
    let c1 = sim.counters;
    assert_eq!(sim.total_sand(), bed.total_sand());
    ((c1.particle_steps - c0.particle_steps) as f64, (c1.flux_pos_um as f64 - c1.flux_neg_um as f64) - (c0.flux_pos_um as f64 - c0.flux_neg_um as f64))
}

/// A plant changes the wind only where its wake, canopy and cover reach: far from one
/// negligible plant (1 cm, 90 % porous) the sand moves as on the same field without it. Any
/// plant puts the kernels in the vegetation mode; this holds only if that mode launches
/// grains by the same rule as the bare one (before, it launched from the fed wind, the bare
/// mode from the undisturbed one: 1.8 × the flux on a 4 mm rough bed). Rough bed (z0 =
/// 4 mm, the paper's Demo 4 value, which Demo 4 gave its sand until 2026-12-25) and u* =
/// 1.12 u*t, where launch speeds decide most.
#[test]
fn a_negligible_plant_changes_nothing_far_from_it() {
    let mut p = SandParams { width: 64, height: 64, cell_size_m: 0.01, friction_velocity_m_s: 0.2, roughness_length_m: Some(0.004), max_particles: 65536, ..Default::default() };
    p.advanced.sand_quantum_m = 8.0e-6;
    let run = |plants: &[PlantSpec]| measured_window(&p, 7, plants, 3000, 1000);
    let bare = run(&[]);
    let tiny = PlantSpec { drag_coefficient: Some(0.1), ..plant(PlantKind::Porous, 0.005, 0.005, 0.01, 0.01, 0.9) };
    let with = run(&[tiny]);
    println!("grain-steps {} vs {} bare, net displacement {:.3e} vs {:.3e}", with.0, bare.0, with.1, bare.1);
    assert!(bare.0 > 1.0e5 && bare.1 > 0.0, "the bare field moves sand: {bare:?}");
    for (name, a, b) in [("grain-steps", with.0, bare.0), ("flux", with.1, bare.1)] {
        assert!((a / b - 1.0).abs() < 0.05, "{name}: {a:.4e} with one negligible plant against {b:.4e} without");
    }
}

/// A cover takes its drag-partition share of the wind's stress from the sand: over a uniform
/// cover of small solid-drag plants (99 % porous so few grains are trapped; C_d = Guan's
/// solid value, so each counts its whole frontal area; λ = 0.012, so Raupach's partition
/// leaves R_t² = 0.66 of the stress) at u* = 0.3 m/s the flux is at most bare sand's at
/// u* × R_t (the wakes, which scale with C_d b h like the partition, only take more) and at
/// least bare sand's under the baked wind's mean factor (the flux is convex in u*) — on a
/// grain bed where the splash cascade carries the transport, on a rough bed (z0 =
/// 4 mm, the paper's Demo 4 value) where aerodynamic launches do, and in the calibrated mode (paper splash, no
/// feedback, Kawamura's law) where launches are everything. Measured (2026-12-25): covered /
/// bare at u*R_t 0.924, 0.885, 0.791; covered / bare under the mean factor 0.780: 1.036,
/// 1.000, 1.105. History: before plants were counted by their drag (`partition_area_m2`)
/// this cover had C_d 0.02, nearly no wakes, and matched u*R_t within 5 %; when the partition
/// only raised the launch threshold the grain bed kept 0.89 of bare sand's flux at u* (the
/// cascade is not gated by a threshold); when the launch ratio was the flux law's
/// q(u*R_t)/q(u*) the rough bed moved 0.48 and the calibrated mode 0.71 of bare sand's at u*R_t.
#[test]
fn a_cover_takes_its_share_of_the_stress_from_the_flux() {
    // 16 plants 2 cm tall, 1.5 cm wide, 8 plant heights apart (λ = 16 × 3e-4 / 0.4096 m² at C_d = C_S).
    let cover: Vec<PlantSpec> = (0..16)
        .map(|i| PlantSpec { drag_coefficient: Some(vegetation::guan_drag_coefficient(0.0)), ..plant(PlantKind::Porous, 0.08 + 0.16 * (i % 4) as f64, 0.08 + 0.16 * (i / 4) as f64, 0.02, 0.015, 0.99) })
        .collect();
    let lambda = cover.iter().map(|s| s.partition_area_m2()).sum::<f64>() / (0.64 * 0.64);
    let r = 1.0 / vegetation::threshold_multiplier(lambda);
    for (bed, z0, calibrated) in [("grain bed", None, false), ("rough bed", Some(0.004), false), ("calibrated mode", None, true)] {
        let params = |u: f64| {
            let mut p = SandParams { width: 64, height: 64, cell_size_m: 0.01, friction_velocity_m_s: u, roughness_length_m: z0, max_particles: 65536, ..Default::default() };
            p.advanced.sand_quantum_m = 8.0e-6;
            if calibrated {
                p.advanced.splash = params::SplashModel::Paper;
                p.advanced.wind_feedback = false;
                p.advanced.flux_law = aeolian_model::physics::FluxLaw::Kawamura;
            }
            p
        };
        let run = |u: f64, plants: &[PlantSpec]| measured_window(&params(u), 3, plants, 2000, 1500);
        let (covered, bare, share) = (run(0.3, &cover), run(0.3, &[]), run(0.3 * r, &[]));
        // The baked wind's mean factor holds the partition and the wakes together; the flux is convex in u*,
        // so the cover moves at least as much as bare sand under that mean wind.
        let mean_factor = {
            let cells = vegetation::bake(&params(0.3), &cover).unwrap().cells;
            cells.iter().map(|c| c[0] as f64).sum::<f64>() / cells.len() as f64
        };
        let mean_wind = run(0.3 * mean_factor, &[]);
        println!("{bed}: λ {lambda:.4}, R_t {r:.3}, mean baked factor {mean_factor:.3}: net displacement {:.4e} over the cover, {:.4e} bare, {:.4e} bare at u* R_t ({:.4}), {:.4e} under the mean wind ({:.4}); grain-steps {:.3e} {:.3e} {:.3e}", covered.1, bare.1, share.1, covered.1 / share.1, mean_wind.1, covered.1 / mean_wind.1, covered.0, bare.0, share.0);
        assert!(bare.0 < 0.9 * 65536.0 * 1500.0, "{bed}: the pool caps the bare run ({:.3e} grain-steps)", bare.0);
        assert!(share.1 > 0.0 && share.1 < 0.8 * bare.1, "{bed}: bare sand moves less at u* R_t: {:.3e} vs {:.3e}", share.1, bare.1);
        // The partition alone leaves u* R_t; the wakes (∝ C_d b h, like the partition) only take more.
        assert!(covered.1 < share.1, "{bed}: the cover's flux {:.4e} exceeds bare sand's at u* R_t ({:.4e})", covered.1, share.1);
        assert!(covered.1 > 0.95 * mean_wind.1, "{bed}: the cover's flux {:.4e} is below bare sand's under the mean baked wind u* {mean_factor:.3} ({:.4e})", covered.1, mean_wind.1);
    }
}

#[test]
fn tussock_casts_a_sand_shadow_in_its_lee() {
    let (p, bed, mut sim) = plant_sim(7, &[plant(PlantKind::Porous, 0.6, 0.64, 0.2, 0.2, 0.5)]);
    let total = sim.total_sand();
    sim.run_steps(2000);
    assert_eq!(sim.total_sand(), total);
    let lee = mean_change(&p, &bed, &sim.bed, |x, y| (0.75..1.5).contains(&x) && (y - 0.64).abs() < 0.08);
    let open = mean_change(&p, &bed, &sim.bed, |x, y| (0.75..1.5).contains(&x) && (y - 0.64).abs() > 0.4);
    let f = sim.vegetation.as_ref().unwrap();
    let i_lee = (32 * 128) + (0.9f64 / 0.02) as usize;
    println!("lee {lee:.1} quanta, open {open:.1} quanta, traps {}, lee cell {:?}, launches {}", sim.counters.plant_traps, f.cells[i_lee], sim.counters.launches);
    assert!(lee > open + 5.0, "no sand shadow: lee {lee:.1}, open {open:.1}");
    assert!(sim.counters.plant_traps > 0);
    // The wind is slower in the lee (factor < 1). The launch ratio there is the calibrated
    // rate at the local shear: on this grain bed just above the threshold it is the open
    // field's (clamped at 1, `LaunchRatioTable`), so the lee keeps its launches and loses
    // flux through shorter hops; it was < 0.9 only while the field's λ = Σ b h / A = 0.012
    // counted the 50 %-porous tussock as a solid cover (before 2026-12-25).
    let u_lee = f.cells[i_lee][0] as f64 * p.friction_velocity_m_s;
    assert!(f.cells[i_lee][0] < 0.95 && u_lee > p.threshold(), "{:?}: u {u_lee:.3}, u*t {:.3}", f.cells[i_lee], p.threshold());
    assert!((0.0..=1.0).contains(&f.cells[i_lee][2]), "{:?}", f.cells[i_lee]);
}

#[test]
fn trunk_cells_never_erode_or_collapse_and_grains_bounce_off_without_a_windward_ramp() {
    // Calibrated mode (paper splash, no feedback). With the literature splash the grains that
    // bounce off the stem rest beside it more often (a ~1 µm/s windward deposit relative to the
    // far field, docs/speed-vs-error.md): the model has no horseshoe vortex to scour it.
    let p = {
        let mut p = veg_params();
        p.advanced.splash = params::SplashModel::Paper;
        p.advanced.wind_feedback = false;
        p
    };
    let bed = flat_bed(128, 64, 50_000, 8);
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.set_plants(&[plant(PlantKind::Trunk, 1.0, 0.64, 0.5, 0.12, 0.0)]).unwrap();
    let trunk: Vec<usize> = (0..bed.cell_count()).filter(|&i| sim.vegetation.as_ref().unwrap().is_trunk(i)).collect();
    assert!(!trunk.is_empty());
    sim.run_steps(2000);
    assert!(sim.counters.plant_collisions > 0);
    for &i in &trunk {
        assert!(sim.bed.sand_q[i] >= bed.sand_q[i], "trunk cell {i} eroded");
    }
    let windward = mean_change(&p, &bed, &sim.bed, |x, y| (0.88..0.94).contains(&x) && (y - 0.64).abs() < 0.05);
    let open = mean_change(&p, &bed, &sim.bed, |x, y| (0.88..0.94).contains(&x) && (y - 0.64).abs() > 0.4);
    println!("windward {windward:.1}, open {open:.1}, collisions {}", sim.counters.plant_collisions);
    // REFERENCE item 10: beside a rigid trunk the bed must not rise above the far field (grains
    // bounce off the stem; a windward ramp would be an artefact of grains stopping on contact).
    assert!(windward <= open + 2.0, "bed rose beside the trunk: {windward:.1} vs {open:.1}");
}

/// The streamlines' contraction beside a rigid trunk (`vegetation::trunk_near_field_log`) in
/// the default mode (literature splash, Owen's feedback in tiles, open edges with an inflow:
/// a periodic field is a lattice of trunks whose wakes cover the far field too): the flanks
/// (R–2R from the axis, beside the stem) lose as much sand as the ring just beyond the near
/// field (3–4.5R), within 2 quanta on average over three seeds (−64 to −65 against −64 to −66
/// since the incoming grains copy the grains in flight; −70 to −74 against −67 to −70 with
/// the one launch speed). Without the near field they lost half as much (−36 against −68
/// quanta: the grains the stem deflects rest there). Sand accounted exactly.
/// (The bed in front of the stem still rises: docs/validation.md, "Scour beside a trunk".)
#[test]
fn a_trunk_scours_its_flanks_in_the_default_mode() {
    let mut excess = Vec::new();
    for seed in [8u32, 9, 10] {
        let mut p = veg_params();
        p.advanced.edges = params::Edges::Open;
        p.advanced.inflow_flux_kg_m_s = 0.02;
        p.advanced.feedback_tile_m = 0.32;
        let bed = flat_bed(128, 64, 50_000, seed);
        let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
        let (x0, y0, r) = (1.0, 0.64, 0.06);
        sim.set_plants(&[plant(PlantKind::Trunk, x0, y0, 0.5, 2.0 * r, 0.0)]).unwrap();
        let total = sim.total_sand() as i64;
        sim.run_steps(2000);
        assert_eq!(sim.total_sand() as i64, total + sim.net_inflow(), "seed {seed}: sand not accounted");
        let beside = |a: f64, b: f64| mean_change(&p, &bed, &sim.bed, |x, y| (x - x0).abs() < r && (a * r..b * r).contains(&(y - y0).abs()));
        let (flanks, outer) = (beside(1.0, 2.0), beside(3.0, 4.5));
        let windward = mean_change(&p, &bed, &sim.bed, |x, y| (x0 - r - 0.06..x0 - r).contains(&x) && (y - y0).abs() < 0.05);
        let f = sim.vegetation.as_ref().unwrap();
        let side = ((y0 + 1.5 * r) / p.cell_size_m) as usize * p.width as usize + (x0 / p.cell_size_m) as usize;
        println!("seed {seed}: flanks {flanks:.1}, beyond the near field {outer:.1}, in front {windward:.1} quanta; the flank's wind factor {:.3}", f.cells[side][0]);
        assert!(f.cells[side][0] > 1.3, "seed {seed}: the flank's wind is not sped up: {:?}", f.cells[side]);
        assert!(flanks < outer + 5.0, "seed {seed}: sand gathers on the flanks: {flanks:.1} against {outer:.1} beyond the near field");
        excess.push(flanks - outer);
    }
    let mean = excess.iter().sum::<f64>() / excess.len() as f64;
    assert!(mean < 2.0, "the flanks lose less than the ring beyond them: {excess:?}");
}

#[test]
fn plants_on_the_boundary_and_overlapping_conserve_sand() {
    let p = veg_params();
    let mut plants = vec![
        plant(PlantKind::Trunk, 0.0, 0.0, 0.3, 0.1, 0.0),
        plant(PlantKind::Porous, 2.56, 1.28, 0.3, 0.4, 0.3),
        plant(PlantKind::Porous, -0.05, 0.6, 0.2, 0.3, 1.0),
        plant(PlantKind::Porous, 1.2, 0.6, 0.2, 5.0, 0.0), // breadth larger than the grid
    ];
    for i in 0..500 {
        plants.push(plant(if i % 2 == 0 { PlantKind::Trunk } else { PlantKind::Porous }, 1.0 + (i % 5) as f64 * 0.01, 0.3, 0.2, 0.1, 0.4));
    }
    let bed = flat_bed(128, 64, 20_000, 9);
    let mut sim = CpuSimulation::new(&p, bed).unwrap();
    sim.set_plants(&plants).unwrap();
    let total = sim.total_sand();
    for _ in 0..10 {
        sim.run_steps(100);
        assert_eq!(sim.total_sand(), total);
    }
    assert_eq!(sim.nonfinite_now(), 0);
    assert!(sim.bed.sand_q.iter().all(|&s| s >= 0));
    // Invalid plants are refused with their field.
    let e = sim.set_plants(&[plant(PlantKind::Porous, 0.5, 0.5, 0.2, 0.2, -0.1)]).unwrap_err();
    assert_eq!(e.field, "plants[0].porosity");
}

/// A scene whose terrain is an exact bed file (what the editor saves) rebuilds that bed bit
/// for bit; a bed of the wrong size or a file that is not a bed is refused, naming
/// `terrain.path`.
#[test]
fn bed_file_scenes_round_trip_exactly() {
    let dir = std::env::temp_dir().join(format!("aeolian_bed_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut sc = Scene::load(&scenes_dir().join("trunk_and_tussock.ron")).unwrap();
    let bed = sc.build_bed(&scenes_dir()).unwrap();
    let mut changed = bed.clone();
    for (i, s) in changed.sand_q.iter_mut().enumerate() {
        *s += (i % 97) as i32;
    }
    changed.bedrock_q[5] = 123;
    aeolian_model::scene::write_bed_file(&dir.join("x.bed"), &changed).unwrap();
    sc.terrain = Terrain::Bed { path: "x.bed".into() };
    std::fs::write(dir.join("x.ron"), sc.to_ron()).unwrap();
    let again = Scene::load(&dir.join("x.ron")).unwrap();
    assert_eq!(again, sc);
    assert_eq!(again.build_bed(&dir).unwrap(), changed);
    let small = SandBed::uniform(4, 4, 10);
    aeolian_model::scene::write_bed_file(&dir.join("small.bed"), &small).unwrap();
    sc.terrain = Terrain::Bed { path: "small.bed".into() };
    match sc.build_bed(&dir) {
        Err(SceneError::Invalid(e)) => assert_eq!(e.field, "terrain.path"),
        other => panic!("wrong-size bed accepted: {other:?}"),
    }
    std::fs::write(dir.join("junk.bed"), b"not a bed").unwrap();
    sc.terrain = Terrain::Bed { path: "junk.bed".into() };
    assert!(matches!(sc.build_bed(&dir), Err(SceneError::Invalid(e)) if e.field == "terrain.path"));
    let _ = std::fs::remove_dir_all(&dir);
}
