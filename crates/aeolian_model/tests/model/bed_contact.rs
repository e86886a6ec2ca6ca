//! How grains meet the bed (issue 12): a step longer than a cell cannot pass through a thin
//! crest, resting grains roll downslope below the angle of repose, ejecta leave from the
//! impact point.

use aeolian_model::passes::{self, Counters, Particle, AIRBORNE, RESTING};
use aeolian_model::*;

fn setup(w: u32, h: u32, p: impl FnOnce(&mut SandParams)) -> (SandParams, KernelParams) {
    let mut sp = SandParams { width: w, height: h, friction_velocity_m_s: 0.0, max_particles: 4096, ..Default::default() };
    p(&mut sp);
    let k = RunSetup::new(&sp, &SandBed::uniform(w, h, 0)).expect("valid").kernel;
    (sp, k)
}

#[test]
fn a_long_step_cannot_fly_through_a_one_cell_crest() {
    let (sp, k) = setup(32, 4, |_| {});
    let dx = sp.cell_size_m as f32;
    // Flat bed at 0.2 mm with one 5 mm wall of cells at x = 10.
    let q = k.quantum_m;
    let mut bed = SandBed::uniform(32, 4, (0.2e-3 / q) as i32);
    for y in 0..4 {
        bed.sand_q[y * 32 + 10] = (5e-3 / q) as i32;
    }
    // 2 mm up, four cells per step along +x: the end point (x ≈ 12.5 cells) is above the bed.
    let start = Particle { pos: [8.5 * dx, 2.0 * dx, 2e-3], flags: AIRBORNE, vel: [4.0 * dx / k.dt, 0.0, 0.0], key: 7 };
    let end = kernel::flight_step(&k, &k.wind_ratio, start.pos, start.vel, &kernel::WindEnv::bare(&k, 0.0), k.dt).0;
    assert!(end[0] > 12.0 * dx && end[2] > passes::surface_bilinear(&k, &bed, end[0], end[1]), "the test's premise: {end:?}");
    let mut p = start;
    let mut c = Counters::default();
    passes::advance_one(&k, 0, &bed, None, &k.wind_ratio, &mut p, &mut c);
    assert_eq!(c.impacts, 1, "the grain met the crest: {p:?}");
    assert!(p.pos[0] > 9.5 * dx && p.pos[0] < 10.5 * dx, "landed on the crest's upwind face: {p:?}");
    // The crossing lies on the bed it hit.
    let z = passes::surface_bilinear(&k, &bed, p.pos[0], p.pos[1]);
    assert!((p.pos[2] - z).abs() < 1e-6, "{} vs {z}", p.pos[2]);
}

/// Drops grains gently on a 20° slope along x and returns the mean downslope shift of the
/// cell they deposit in, in cells (positive = downhill).
fn mean_roll_cells(roll_grains: f64) -> f64 {
    let (w, h) = (64u32, 16u32);
    let (sp, k) = setup(w, h, |p| p.advanced.rest_roll_length_grains = roll_grains);
    let dx = sp.cell_size_m;
    let q = k.quantum_m as f64;
    let slope = 20f64.to_radians().tan();
    let mut bed = SandBed::uniform(w, h, 0);
    for (i, s) in bed.sand_q.iter_mut().enumerate() {
        // Height falls along +x (downhill towards +x) inside the strip used below.
        *s = (((w as f64 - (i % w as usize) as f64) * dx * slope) / q).round() as i32;
    }
    let (mut shift, mut n) = (0.0, 0u32);
    for g in 0..20_000u32 {
        let u = |j: u32| rng::unit_open0(rng::hash4(99, g, j, 0)) as f32;
        let x = (16.0 + 32.0 * u(0)) * dx as f32;
        let y = u(1) * (h as f32) * dx as f32;
        let z = passes::surface_bilinear(&k, &bed, x, y) + 1e-5;
        let mut p = Particle { pos: [x, y, z], flags: AIRBORNE, vel: [0.0, 0.0, -0.02], key: g };
        let from = passes::cell_of(&k, p.pos) as u32 % w;
        let mut c = Counters::default();
        for s in 0..50 {
            passes::advance_one(&k, s, &bed, None, &k.wind_ratio, &mut p, &mut c);
            if p.flags == RESTING {
                break;
            }
        }
        assert_eq!(p.flags, RESTING, "a gently dropped grain rests");
        shift += (passes::cell_of(&k, p.pos) as u32 % w) as f64 - from as f64;
        n += 1;
    }
    shift / n as f64
}

#[test]
fn resting_grains_roll_downslope_by_the_set_distance() {
    assert_eq!(mean_roll_cells(0.0), 0.0);
    // Expected: roll length × tan 20° / tan 33.5° along x, in cells (1 cm): 40 grains of
    // 0.15 mm = 6 mm → 3.3 mm = 0.33 cells.
    let expect = 40.0 * 0.15e-3 * (20f64.to_radians().tan() / 33.5f64.to_radians().tan()) / 0.01;
    let got = mean_roll_cells(40.0);
    assert!((got - expect).abs() < 0.1 * expect, "mean shift {got:.4} cells, expected {expect:.4}");
}

#[test]
fn ejecta_leave_from_the_impact_point() {
    let (_, k) = setup(16, 16, |_| {});
    let dx = k.cell_size;
    let mut bed = SandBed::uniform(16, 16, 1000);
    // A fast grain hits the flat bed near the corner of cell (5, 7): it ejects several grains.
    let hit = [5.9 * dx, 7.15 * dx];
    let mut parts = vec![Particle::default(); 4096];
    let v = [4.0f32, 0.0, -1.0];
    parts[0] = Particle { pos: [hit[0] - v[0] * 1e-4, hit[1], bed.surface_q(0) as f32 * k.quantum_m - v[2] * 1e-4], flags: AIRBORNE, vel: v, key: 3 };
    let out = passes::advance(&k, 0, &bed, None, &k.wind_ratio, &mut parts);
    let asked: u32 = out.ejecta.iter().map(|e| e.1).sum();
    assert!(asked >= 1, "{out:?}");
    let mut pending = vec![0u32; 3 * 256];
    out.add_ejecta_to(&mut pending);
    parts[0] = Particle::default();
    let mut c = Counters::default();
    passes::entrain(&k, 1, &mut bed, &mut parts, &mut pending, None, &aeolian_model::feedback::FeedbackState::new(&k), &mut c);
    assert_eq!(c.ejections, asked as u64);
    for p in parts.iter().filter(|p| p.flags == AIRBORNE) {
        assert!((p.pos[0] - hit[0]).abs() < dx / 512.0 && (p.pos[1] - hit[1]).abs() < dx / 512.0, "ejectum at {:?}, impact at {hit:?}", p.pos);
    }
    assert!(pending.iter().all(|&n| n == 0), "requests consumed");
}

/// Grid-noise fraction and anisotropy of a 64 × 64 patch of 2.5 mm cells after 60 s at
/// u* = 0.3 m/s (literature mode, 8 µm quanta, as the ripple demos).
fn small_ripple_patch(roll_grains: f64) -> analysis::RippleMeasures {
    let mut p = SandParams {
        width: 64,
        height: 64,
        cell_size_m: 0.0025,
        friction_velocity_m_s: 0.3,
        roughness_length_m: Some(5e-6),
        dt_s: 0.005,
        max_particles: 16384,
        ..Default::default()
    };
    p.advanced.sand_quantum_m = 8e-6;
    p.advanced.rest_roll_length_grains = roll_grains;
    let mut bed = SandBed::uniform(64, 64, 2500);
    for (i, s) in bed.sand_q.iter_mut().enumerate() {
        *s += (rng::hash4(5, i as u32, 0, 0) % 25) as i32; // 0.2 mm of noise
    }
    let mut sim = CpuSimulation::new(&p, bed).expect("valid");
    let total = sim.total_sand();
    sim.run_steps(12_000);
    assert_eq!(sim.total_sand(), total);
    analysis::measure(&analysis::HeightGrid::from_bed(&sim.bed, p.cell_size_m, p.advanced.sand_quantum_m), 0.0)
}

#[test]
fn downslope_roll_damps_cell_scale_noise() {
    let (off, on) = (small_ripple_patch(0.0), small_ripple_patch(10.0));
    eprintln!("roll off: {off:?}\nroll on:  {on:?}");
    // Without gravity below the repose angle, shot noise at 2–4 cells dominates the bed.
    assert!(off.grid_noise_fraction > 0.5, "{off:?}");
    assert!(on.grid_noise_fraction < 0.75 * off.grid_noise_fraction, "roll on {:.3} vs off {:.3}", on.grid_noise_fraction, off.grid_noise_fraction);
    assert!(on.rms_m < off.rms_m, "creep smooths the relief it does not organise");
}
