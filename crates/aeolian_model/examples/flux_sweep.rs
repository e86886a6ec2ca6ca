//! Steady flux over a flat bed against the flux laws (REFERENCE item 2), for both splash
//! models. cargo run --release -p aeolian_model --example flux_sweep -- [d_mm]
use aeolian_model::params::SplashModel;
use aeolian_model::*;
use std::time::Instant;

fn main() {
    let d: f64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0.25) * 1e-3;
    for (splash, fb) in [(SplashModel::Literature, true), (SplashModel::Paper, false)] {
        for u in [0.3, 0.4, 0.5] {
            let mut p = SandParams { width: 200, height: 16, cell_size_m: 0.02, grain_diameter_m: d, friction_velocity_m_s: u, dt_s: 0.004, max_particles: 1 << 20, ..Default::default() };
            p.advanced.splash = splash;
            p.advanced.wind_feedback = fb;
            let mut sim = CpuSimulation::new(&p, SandBed::uniform(200, 16, 100_000)).unwrap();
            let t = Instant::now();
            sim.run_steps(2500);
            let c0 = sim.counters;
            sim.run_steps(2500);
            let q = scene::mean_flux(&p, sim.counters.flux_pos_um - c0.flux_pos_um, sim.counters.flux_neg_um - c0.flux_neg_um, 10.0);
            let m = p.advanced.materials;
            let ut = p.threshold();
            let uit = 0.8 * ut;
            let kok = physics::saturated_flux(FluxLaw::Kok2012, u, ut, d, &m);
            let bag = physics::saturated_flux(FluxLaw::Bagnold, u, ut, d, &m);
            println!("{splash:?} u* {u}: q {q:.4} kg/m/s (Bagnold {bag:.4}, Kok {kok:.4}; u*it {uit:.3}); bed u* {:.3}; airborne {}; wall {:.0} s",
                sim.feedback.bed_shear_velocity_m_s, sim.counters.airborne(), t.elapsed().as_secs_f64());
        }
    }
}
