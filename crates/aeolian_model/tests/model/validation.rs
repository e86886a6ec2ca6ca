//! Validation against the literature (REFERENCE.md) where the result is deterministic. Each
//! test states its source, its tolerance and prints the number it got; the stochastic
//! scene-level checks (ripple wavelength, emergent flux) are in docs/speed-vs-error.md.

use aeolian_model::kernel::KernelParams;
use aeolian_model::params::SplashModel;
use aeolian_model::passes::{self, Impact};
use aeolian_model::*;

/// REFERENCE item 4 test: 10⁴ grains of d = 0.2 mm at 3 m/s and 12° into a resting bed.
/// Literature splash: rebound fraction ≥ 0.85, mean restitution 0.5–0.8, mean vertical
/// restitution > 1, ejecta per impact ≥ 1, mean ejection speed < 0.6 m/s, and no event
/// creates kinetic energy. The paper's rule must fail the restitution checks.
#[test]
fn splash_statistics_match_the_literature_and_the_paper_rule_does_not() {
    let mut p = SandParams { grain_diameter_m: 0.2e-3, ..Default::default() };
    p.advanced.splash = SplashModel::Literature;
    let k = KernelParams::new(&p, 0.0);
    let th = 12f32.to_radians();
    let v = [3.0 * th.cos(), 0.0, -3.0 * th.sin()];
    let n = [0.0, 0.0, 1.0];
    let (mut reb, mut e_sum, mut ez_sum, mut ejecta, mut ej_speed, mut ej_n) = (0u32, 0.0f64, 0.0f64, 0u64, 0.0f64, 0u64);
    let trials = 10_000u32;
    for key in 0..trials {
        let (fate, ne) = passes::literature_impact(&k, v, n, key, 3, true);
        let mut out_e = 0.0f64;
        if let Impact::Rebound(o) = fate {
            reb += 1;
            e_sum += (kernel::length(o) / 3.0) as f64;
            ez_sum += (o[2] / -v[2]) as f64;
            out_e += kernel::dot(o, o) as f64;
        }
        ejecta += ne as u64;
        for j in 0..ne {
            let r = |i: u32| rng::unit_open0(rng::hash4(key, j, i, 77));
            let ev = passes::ejecta_velocity(&k, r(0), r(1), r(2));
            ej_speed += kernel::length(ev) as f64;
            ej_n += 1;
            out_e += kernel::dot(ev, ev) as f64;
        }
        assert!(out_e <= 9.0 * (1.0 + 1e-5), "impact {key} created energy: {out_e} > 9");
    }
    let reb_frac = reb as f64 / trials as f64;
    let (e, ez) = (e_sum / reb as f64, ez_sum / reb as f64);
    let per_impact = ejecta as f64 / trials as f64;
    let ej_mean = ej_speed / ej_n as f64;
    println!("literature splash: rebound {reb_frac:.3}, e {e:.3}, e_z {ez:.3}, ejecta/impact {per_impact:.2}, ejection speed {ej_mean:.3} m/s");
    assert!(reb_frac >= 0.85);
    assert!((0.5..=0.8).contains(&e));
    assert!(ez > 1.0);
    assert!(per_impact >= 1.0);
    assert!(ej_mean < 0.6);
    // The paper's rule (damped wall bounce, one-grain splash): vertical restitution 0.6 < 1,
    // and the splash replaces the impactor, so the bed gains nothing and ejects one at most.
    p.advanced.splash = SplashModel::Paper;
    let k = KernelParams::new(&p, 0.0);
    let (mut ez_p, mut nreb) = (0.0f64, 0u32);
    for key in 0..trials {
        if let Impact::Rebound(o) = passes::paper_impact(&k, v, n, key, 3, true) {
            ez_p += (o[2] / -v[2]) as f64;
            nreb += 1;
        }
    }
    let ez_p = ez_p / nreb as f64;
    println!("paper rule: vertical restitution {ez_p:.3} (fails the > 1 check)");
    assert!(ez_p < 1.0);
}

/// REFERENCE item 2 test, calibrated mode: the steady flux ratio q(0.5)/q(0.3) on a flat bed
/// is the scene's law's own ratio within 10 % (Kok 2012 with u*it = 0.8 u*ft: 3.85 for
/// d = 0.25 mm; Bagnold: (5/3)³ = 4.63).
#[test]
fn calibrated_flux_scaling_follows_the_selected_law() {
    for law in [FluxLaw::Kok2012, FluxLaw::Bagnold] {
        let mut q = Vec::new();
        let mut target = Vec::new();
        for u in [0.3, 0.5] {
            let mut p = SandParams { width: 100, height: 16, cell_size_m: 0.02, grain_diameter_m: 0.25e-3, friction_velocity_m_s: u, max_particles: 1 << 18, ..Default::default() };
            p.advanced.splash = SplashModel::Paper;
            p.advanced.wind_feedback = false;
            p.advanced.flux_law = law;
            let mut sim = CpuSimulation::new(&p, SandBed::uniform(100, 16, 100_000)).unwrap();
            sim.run_steps(750);
            let c0 = sim.counters;
            sim.run_steps(1500);
            q.push(scene::mean_flux(&p, sim.counters.flux_pos_um - c0.flux_pos_um, sim.counters.flux_neg_um - c0.flux_neg_um, 6.0));
            target.push(sim.setup.calibration.target_flux_kg_m_s);
        }
        let (got, want) = (q[1] / q[0], target[1] / target[0]);
        println!("{law:?}: q(0.5)/q(0.3) = {got:.2}, law {want:.2}");
        assert!((got / want - 1.0).abs() < 0.10, "{law:?}: {got} vs {want}");
    }
}

/// Owen's feedback (REFERENCE deviation 5): over a flat bed in steady saltation the fluid
/// shear at the bed falls below the fluid threshold (aerodynamic entrainment stops; the
/// splash sustains transport) but stays above zero, and it falls as u* rises, so the extra
/// stress goes into the grains. Tolerance: bed u* in (0.3, 1.0) u*t at u* = 0.4 and 0.5.
#[test]
fn wind_feedback_holds_the_bed_shear_near_threshold() {
    let mut shear = Vec::new();
    for u in [0.4, 0.5] {
        let p = SandParams { width: 100, height: 16, cell_size_m: 0.02, grain_diameter_m: 0.25e-3, friction_velocity_m_s: u, max_particles: 1 << 20, ..Default::default() };
        let mut sim = CpuSimulation::new(&p, SandBed::uniform(100, 16, 100_000)).unwrap();
        let total = sim.total_sand();
        sim.run_steps(1500);
        assert_eq!(sim.total_sand(), total);
        let ut = p.threshold() as f32;
        let b = sim.feedback.bed_shear_velocity_m_s;
        println!("u* {u}: bed fluid shear {b:.3} m/s (u*t {ut:.3}), airborne {}", sim.counters.airborne());
        assert!(b > 0.3 * ut && b < ut, "u* {u}: bed shear {b}");
        assert!(!sim.feedback.open);
        shear.push(b);
    }
    assert!(shear[1] <= shear[0] * 1.02, "{shear:?}");
}
