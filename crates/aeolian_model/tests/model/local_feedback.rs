//! The wind feedback resolved in tiles (issue 13 item 1): on a uniform field it reproduces
//! the mean-field feedback; over a stand of plants the sheltered tiles carry fewer grains
//! and a lower bed shear than open sand upwind; a flux growing from an open edge saturates.

use super::{flat_bed, plant};
use aeolian_model::*;

fn literature(w: u32, h: u32, u: f64, seed: u64, tile_m: f64) -> SandParams {
    let mut p = SandParams { width: w, height: h, friction_velocity_m_s: u, max_particles: 65536, seed, ..Default::default() };
    p.grain_diameter_m = 0.2e-3;
    p.advanced.sand_quantum_m = 4e-6;
    p.advanced.feedback_tile_m = tile_m;
    p
}

/// (mean flux kg/m/s over the last half, bed shear at the end m/s) of a plant-free periodic run.
fn steady(p: &SandParams) -> (f64, f64) {
    let mut sim = CpuSimulation::new(p, flat_bed(p.width, p.height, 20_000, p.seed as u32)).unwrap();
    sim.run_steps(750);
    let before = sim.counters;
    sim.run_steps(750);
    let disp = (sim.counters.flux_pos_um - before.flux_pos_um) as f64 - (sim.counters.flux_neg_um - before.flux_neg_um) as f64;
    let q = scene::mean_flux(p, disp as u64, 0, 750.0 * p.dt_s);
    (q, sim.feedback.bed_shear_velocity_m_s as f64)
}

/// On a plant-free periodic field the tiled feedback gives the mean-field result within the
/// run-to-run noise: |mean(tiled) − mean(one tile)| ≤ 3 × the standard error over 3 seeds
/// (plus 2 %), for the flux and the bed shear.
#[test]
fn tiles_reproduce_the_mean_field_on_a_uniform_field() {
    let (w, h) = (100, 50); // 1 m × 0.5 m: 4 × 2 tiles of 0.25 m
    let runs = |tile: f64| -> Vec<(f64, f64)> { (1..=3).map(|seed| steady(&literature(w, h, 0.4, seed, tile))).collect() };
    let tiled = runs(0.25);
    let mean = runs(0.0);
    assert_eq!(literature(w, h, 0.4, 1, 0.25).feedback_tiles(), (4, 2));
    let stats = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
        (m, (var / v.len() as f64).sqrt())
    };
    for (name, pick) in [("flux", 0usize), ("bed shear", 1)] {
        let a: Vec<f64> = tiled.iter().map(|r| if pick == 0 { r.0 } else { r.1 }).collect();
        let b: Vec<f64> = mean.iter().map(|r| if pick == 0 { r.0 } else { r.1 }).collect();
        let ((ma, sa), (mb, sb)) = (stats(&a), stats(&b));
        println!("{name}: tiled {ma:.5} ± {sa:.5}, one tile {mb:.5} ± {sb:.5}");
        assert!((ma - mb).abs() <= 3.0 * (sa * sa + sb * sb).sqrt() + 0.02 * mb, "{name}: tiled {a:?} vs one tile {b:?}");
    }
}

/// A dense stand of tussocks over the downwind half of an open field: its tiles carry fewer
/// grains and a lower bed fluid shear than the open sand upwind of it.
#[test]
fn a_sheltered_patch_carries_fewer_grains_and_a_lower_bed_shear() {
    let mut p = literature(160, 40, 0.45, 2, 0.2); // 1.6 m × 0.4 m: 8 × 2 tiles
    p.advanced.edges = Edges::Open;
    p.advanced.inflow_flux_kg_m_s = 0.01;
    let stand: Vec<PlantSpec> = (0..8)
        .flat_map(|i| (0..4).map(move |j| (i, j)))
        .map(|(i, j)| plant(PlantKind::Porous, 0.85 + i as f64 * 0.09, 0.05 + j as f64 * 0.1, 0.08, 0.05, 0.3))
        .collect();
    let mut sim = CpuSimulation::new(&p, flat_bed(160, 40, 20_000, 2)).unwrap();
    sim.set_plants(&stand).unwrap();
    sim.run_steps(1500);
    let k = *sim.kernel();
    let mut grains = vec![0u32; 16];
    for g in sim.particles.iter().filter(|g| g.flags == passes::AIRBORNE) {
        grains[kernel::feedback_tile(&k, g.pos[0], g.pos[1])] += 1;
    }
    // Column 3 of tiles (0.6–0.8 m) is open sand just upwind; columns 5–6 (1.0–1.4 m) lie in the stand.
    let col = |c: usize, v: &[f32]| (v[c] + v[8 + c]) / 2.0;
    let g: Vec<f32> = grains.iter().map(|&n| n as f32).collect();
    let (open_g, shel_g) = (col(3, &g), (col(5, &g) + col(6, &g)) / 2.0);
    let (open_s, shel_s) = (col(3, &sim.feedback.bed_shear), (col(5, &sim.feedback.bed_shear) + col(6, &sim.feedback.bed_shear)) / 2.0);
    println!("grains per tile: open {open_g}, sheltered {shel_g}; bed shear open {open_s:.3}, sheltered {shel_s:.3} m/s; tile factors {:?}", sim.feedback.tile_factor);
    assert!(shel_g < 0.7 * open_g, "sheltered tiles carry {shel_g} grains vs {open_g} upwind");
    assert!(shel_s < open_s, "sheltered bed shear {shel_s} vs open {open_s}");
    assert_eq!(sim.total_sand() as i64, flat_bed(160, 40, 20_000, 2).total_sand() as i64 + sim.net_inflow());
}

/// Under a cover that leaves no cell a launch ratio (Demo 4's plants given solid drag, C_d =
/// C_S, so each counts its whole frontal area: `WindField::can_launch` is false) entrainment
/// skips its walk over the cells for aerodynamic launches, and the skip is exact: the same steps with one far cell given a ratio of 10⁻³⁰ (the walk runs and every
/// attempt is refused) leave the bed, the grains and the counters bit for bit the same.
/// Ejecta asked for under the cover still launch.
#[test]
fn a_shut_cover_skips_the_launch_walk_exactly() {
    let dir = super::scenes_dir();
    let mut scene = Scene::load(&dir.join("demo4_vegetation_cover.ron")).unwrap();
    for s in &mut scene.plants {
        s.drag_coefficient = Some(vegetation::guan_drag_coefficient(0.0));
    }
    let p = scene.params();
    let bed0 = scene.build_bed(&dir).unwrap();
    let shut = vegetation::bake(&p, &scene.plants).expect("Demo 4 has plants");
    assert!(!shut.can_launch(), "Demo 4's plants with solid drag must shut every cell for this test");
    let mut ajar = shut.clone();
    ajar.cells[0][2] = 1e-30;
    assert!(ajar.can_launch());
    let mut k = RunSetup::new(&p, &bed0).unwrap().kernel;
    sim::apply_vegetation(&mut k, Some(&shut));
    assert!(k.launch_prob > 0.0 && k.vegetation == 1, "open sand must launch for the test to mean anything");
    let nc = bed0.cell_count();
    let run = |field: &WindField| {
        let mut fb = feedback::FeedbackState::new(&k);
        fb.tile_factor = feedback::tile_wind_factors(&k, Some(field));
        let (mut bed, mut parts, mut c) = (bed0.clone(), vec![Particle::default(); p.max_particles as usize], Counters::default());
        let mut pending = vec![0u32; 3 * nc];
        for step in 0..12u32 {
            // Two cells ask for ejecta every step, from the middle of the cell.
            for cell in [1000 + 37 * step as usize, nc - 1 - 101 * step as usize] {
                pending[cell] += 3;
                pending[nc + cell] += 3 * 512;
                pending[2 * nc + cell] += 3 * 512;
            }
            passes::entrain(&k, step, &mut bed, &mut parts, &mut pending, Some(field), field.can_launch(), &fb, &mut c);
        }
        (bed.sand_q, parts, c)
    };
    let (skipped, walked) = (run(&shut), run(&ajar));
    assert!(skipped.0 == walked.0 && skipped.1 == walked.1, "skipping the refused attempts changed the bed or the grains");
    assert_eq!(skipped.2, walked.2, "skipping the refused attempts changed the counters");
    let c = skipped.2;
    assert!(c.ejections > 0 && c.launches == c.ejections, "ejecta must launch under the shut cover, nothing else: {c:?}");
}

/// Every shipped scene that moves sand (all but the real-GPU benchmark, too large for a
/// test) fits its grains in its pool and, in the default mode, feels Owen's feedback: over
/// its first 2 s no more than 0.1 % of its launches are refused by a full pool, and its
/// tiles' bed shear falls below their grain-free air's. Demo 4 failed both while its sand
/// had the paper's z0 = 4 mm (docs/validation.md, "Demo 4 on the sand's own roughness"): the
/// grains flew in still air below z0, so no tile's shear fell, and every hop was a fresh
/// launch — 18 M of 80 M refused in 30 s. Sand conserved (open edges: with the net inflow).
#[test]
fn shipped_scenes_fit_their_pool_and_feel_the_feedback() {
    let dir = super::scenes_dir();
    let mut checked = 0;
    for path in super::shipped_scenes() {
        if path.file_name().is_some_and(|n| n == "bench_gpu_1024.ron") {
            continue;
        }
        let scene = Scene::load(&path).unwrap();
        let p = scene.params();
        let bed = scene.build_bed(&dir).unwrap();
        let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
        sim.set_plants(&scene.plants).unwrap();
        sim.run_steps((2.0 / p.dt_s).round() as u32);
        let c = sim.counters;
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(sim.total_sand() as i64, bed.total_sand() as i64 + sim.net_inflow(), "{name}: sand not accounted");
        println!("{name}: {} launches, {} refused, {} in flight", c.launches, c.throttled, c.airborne());
        assert!(c.launches > 1000, "{name}: nothing moves ({} launches)", c.launches);
        assert!(c.throttled as f64 <= 1e-3 * c.launches as f64, "{name}: the pool refused {} of {} launches", c.throttled, c.launches);
        if p.advanced.wind_feedback {
            let fb = &sim.feedback;
            let fed = fb.bed_shear.iter().zip(&fb.tile_factor).map(|(&b, &f)| b as f64 / (f as f64 * p.friction_velocity_m_s)).sum::<f64>() / fb.bed_shear.len() as f64;
            println!("{name}: the tiles' bed shear {fed:.3} of their grain-free air's");
            assert!(fed < 0.95, "{name}: the grains take no stress from the wind (bed shear {fed:.3} of the grain-free air's)");
        }
        checked += 1;
    }
    assert!(checked >= 8, "{checked} scenes");
}
