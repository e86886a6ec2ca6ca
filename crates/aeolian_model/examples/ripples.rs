//! Ripple experiment (REFERENCE item 9): flat bed with 0.1 mm noise, d = 0.2 mm, one u*;
//! prints the dominant along-wind wavelength, relief and ripple index over time.
//!
//! cargo run --release -p aeolian_model --example ripples -- [u*] [seconds] [splash: paper|literature]
use aeolian_model::analysis::ripple_spectrum;
use aeolian_model::params::SplashModel;
use aeolian_model::scene::{Scene, Terrain};
use aeolian_model::CpuSimulation;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let u: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(0.3);
    let secs: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(60.0);
    let splash = match args.get(3).map(String::as_str) {
        Some("paper") => SplashModel::Paper,
        _ => SplashModel::Literature,
    };
    let cell: f64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(0.005);
    let w: u32 = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(256);
    let mut scene = Scene {
        name: "ripples".into(),
        grid: (w, 32),
        cell_size_m: cell,
        grain_diameter_m: 0.2e-3,
        friction_velocity_m_s: u,
        wind_direction_deg: 0.0,
        roughness_length_m: None,
        repose_angle_deg: 33.5,
        dt_s: 0.004,
        duration_s: secs,
        max_particles: 262_144,
        seed: 7,
        terrain: Terrain::Flat { perturbation_m: 1e-4 },
        bedrock_depth_m: 0.02,
        advanced: Default::default(),
        plants: vec![],
    };
    scene.advanced.splash = splash;
    scene.advanced.wind_feedback = true;
    let p = scene.params();
    let bed = scene.build_bed(std::path::Path::new(".")).unwrap();
    let mut sim = CpuSimulation::new(&p, bed).unwrap();
    let c = sim.setup.calibration;
    println!("u* {u} splash {splash:?}: target q {:.4} kg/m/s, L {:.3} m, launch prob {:.3e}", c.target_flux_kg_m_s, c.transport_length_m, c.launch_prob);
    let t0 = Instant::now();
    let total0 = sim.total_sand();
    let steps_per = (10.0 / p.dt_s).round() as u32;
    let mut t = 0.0;
    while t < secs - 1e-9 {
        sim.run_steps(steps_per);
        t += 10.0;
        diag(&sim);
        let s = ripple_spectrum(&sim.bed, p.cell_size_m, p.advanced.sand_quantum_m);
        let cn = &sim.counters;
        println!(
            "t {t:5.0} s  u*eff {:.3}  λ {:.3} m (mean {:.3})  H {:.2} mm  λ/H {:5.1}  airborne {}  ej/imp {:.2}  wall {:.0} s  Δsand {}",
            sim.feedback.bed_shear_velocity_m_s, s.wavelength_m, s.mean_wavelength_m, s.height_m * 1e3, s.index(), cn.airborne(),
            cn.ejections as f64 / cn.impacts.max(1) as f64, t0.elapsed().as_secs_f64(), sim.total_sand() as i64 - total0 as i64
        );
    }
}

#[allow(dead_code)]
pub fn diag(sim: &CpuSimulation) {
    let a: Vec<_> = sim.particles.iter().filter(|p| p.flags == 1).collect();
    let n = a.len().max(1) as f64;
    let hi = a.iter().filter(|p| p.pos[2] > 0.05).count();
    let mz = a.iter().map(|p| p.pos[2] as f64).sum::<f64>() / n;
    let mv = a.iter().map(|p| p.vel[0] as f64).sum::<f64>() / n;
    let mvz = a.iter().map(|p| (p.vel[2] as f64).abs()).sum::<f64>() / n;
    println!("  diag: n {} z>5cm {hi} mean z {mz:.4} mean vx {mv:.3} mean |vz| {mvz:.3}", a.len());
}
