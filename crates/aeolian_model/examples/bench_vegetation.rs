//! Vegetation cost: wind-field bake time (a full bake, and re-baking after one plant moved,
//! through a kept `WindBaker`) and CPU saltation cost with 0, 10, 100, 1000 plants
//! on Demo 1's 256 × 256 grid at u* = 0.5 m/s (at Demo 1's 0.2 m/s a cover of 100 tussocks on
//! 6.5 m² raises the threshold above u* and stops transport, so there is nothing to time),
//! and the launch-ratio table a field's first bake calibrates (`vegetation::LaunchRatioTable`).
//! `cargo run --release -p aeolian_model --example bench_vegetation`

use aeolian_model::*;
use std::time::Instant;

fn main() {
    let scene = Scene::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/scenes/bench_demo1_1cm.ron"))).unwrap();
    let mut p = scene.params();
    p.friction_velocity_m_s = 0.5;
    p.max_particles = 262_144;
    // The launch-ratio table a field's first bake calibrates (kept for the process after):
    // this benchmark's settings and the vegetation demos'.
    println!("| settings | launch-ratio table, first bake (ms) |");
    println!("|---|---|");
    let scenes = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/scenes/");
    let mut settings = vec![("bench_demo1_1cm at u* = 0.5 m/s".to_string(), p.clone())];
    for name in ["demo3_sand_shadow", "demo4_vegetation_cover", "trunk_and_tussock"] {
        if let Ok(s) = Scene::load(&std::path::Path::new(scenes).join(format!("{name}.ron"))) {
            settings.push((name.to_string(), s.params()));
        }
    }
    for (name, q) in &settings {
        let t = Instant::now();
        let table = vegetation::LaunchRatioTable::new(q);
        println!("| {name} | {:.0} (u*t {:.3}, u* {:.3} m/s) |", t.elapsed().as_secs_f64() * 1e3, table.u_t, table.u_star);
    }
    println!();
    println!("| plants | full bake (ms) | one plant moved (ms) | saltation, 500 steps after a 1000-step spin-up (s) | particle-steps/s |");
    println!("|---|---|---|---|---|");
    for n in [0usize, 10, 100, 1000] {
        let plants = vegetation::benchmark_cover(n, 2.56, 2.56);
        // Best of 3 (the VM's timings vary run to run).
        let mut baker = vegetation::WindBaker::default();
        let (mut bake_ms, mut move_ms) = (f64::MAX, f64::MAX);
        let mut moved = plants.clone();
        for rep in 0..3 {
            let t = Instant::now();
            let field = vegetation::bake(&p, &plants);
            bake_ms = bake_ms.min(t.elapsed().as_secs_f64() * 1e3);
            drop(field);
            if n > 0 {
                baker.bake(&p, &moved);
                moved[n / 2].position_m.0 += 0.013 * (rep as f64 + 1.0);
                let t = Instant::now();
                let (field, stats) = baker.bake(&p, &moved);
                move_ms = move_ms.min(t.elapsed().as_secs_f64() * 1e3);
                assert!(n == 1 || !stats.full);
                drop(field);
            }
        }
        let mut sim = CpuSimulation::new(&p, scene.build_bed(std::path::Path::new(".")).unwrap()).unwrap();
        sim.set_plants(&plants).unwrap();
        sim.run_steps(1000);
        let c0 = sim.counters.particle_steps;
        let t = Instant::now();
        sim.run_steps(500);
        let s = t.elapsed().as_secs_f64();
        let moved = if n > 0 { format!("{move_ms:.1}") } else { "–".into() };
        println!("| {n} | {bake_ms:.1} | {moved} | {s:.2} | {:.1} M |", (sim.counters.particle_steps - c0) as f64 / s / 1e6);
    }
}
