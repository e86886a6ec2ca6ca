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

/// The ejecta number on a tilted bed follows the energy the impactor leaves in it (Ho et al.
/// 2012's energy splitting, with the fitted restitution): a 12° impact at 3 m/s on a face
/// turned 5° towards it (a stoss) ejects (1 − e(17°)²)/(1 − e(12°)²) = 1.12 times as many
/// grains as on the flat bed, on a face turned 5° away (a lee) 0.87 times, and the flat bed
/// keeps the measured a v/√(gd). Without the tilt's dependence all three would agree.
#[test]
fn ejecta_number_follows_the_energy_left_in_a_tilted_bed() {
    let p = SandParams { grain_diameter_m: 0.2e-3, ..Default::default() };
    let k = KernelParams::new(&p, 0.0);
    let th = 12f32.to_radians();
    let v = [3.0 * th.cos(), 0.0, -3.0 * th.sin()];
    let mean_ejecta = |tilt_deg: f32| {
        // Positive tilt: the face rises downwind (its normal leans upwind, towards the grain).
        let (s, c) = tilt_deg.to_radians().sin_cos();
        let n = [-s, 0.0, c];
        let trials = 20_000u32;
        let total: u64 = (0..trials).map(|key| passes::literature_impact(&k, v, n, key, 3, true).1 as u64).sum();
        total as f64 / trials as f64
    };
    let (flat, stoss, lee) = (mean_ejecta(0.0), mean_ejecta(5.0), mean_ejecta(-5.0));
    let [e0, e1] = passes::REBOUND_E.map(f64::from);
    let loss = |deg: f64| 1.0 - (e0 - e1 * deg.to_radians().sin()).powi(2);
    let measured = k.ejecta_per_speed as f64 * 3.0;
    let (want_stoss, want_lee) = (loss(17.0) / loss(12.0), loss(7.0) / loss(12.0));
    println!("ejecta per impact: flat {flat:.3} (a v/√(gd) = {measured:.3}), stoss {:.3}× (want {want_stoss:.3}), lee {:.3}× (want {want_lee:.3})", stoss / flat, lee / flat);
    assert!((flat / measured - 1.0).abs() < 0.02, "flat bed: {flat} vs {measured}");
    assert!((stoss / flat - want_stoss).abs() < 0.02, "stoss: {}", stoss / flat);
    assert!((lee / flat - want_lee).abs() < 0.02, "lee: {}", lee / flat);
}

/// Measured sand-on-sand impacts: (impact angle °, rebound angle °, restitution e), series
/// means as tabulated in docs/validation.md ("Splash"): Zhou et al. 2006, Rice et al. 1995
/// (coarse, medium, fine), Chen et al. 2018, Willetts & Rice 1989 (coarse, medium, fine),
/// Gordon & McKenna Neuman 2009.
const SAND_IMPACTS: [(f32, f32, f32); 28] = [
    (8.0, 46.97, 0.63), (11.5, 47.53, 0.61),
    (14.62, 23.04, 0.57), (11.55, 30.22, 0.57), (10.52, 40.17, 0.553),
    (23.2, 32.83, 0.38), (21.8, 35.59, 0.40), (21.9, 29.90, 0.45), (30.7, 43.0, 0.32), (30.6, 33.28, 0.37),
    (37.6, 44.16, 0.27), (47.1, 57.62, 0.20), (46.6, 50.97, 0.19), (46.0, 39.88, 0.22),
    (12.7, 19.1, 0.63), (17.8, 25.2, 0.57), (23.2, 21.4, 0.54), (27.7, 27.2, 0.46),
    (11.7, 24.9, 0.61), (18.2, 33.4, 0.53), (21.4, 33.3, 0.50), (26.3, 44.7, 0.40),
    (9.5, 38.8, 0.57), (15.4, 42.0, 0.50), (19.7, 42.2, 0.48), (24.9, 42.5, 0.46),
    (8.5, 22.8, 0.79), (9.5, 18.0, 0.64),
];

/// The literature splash's rebound against the measured sand-on-sand impacts: rms error of
/// the restitution e ≤ 0.06 and of the vertical restitution e_z = e sin θ_out / sin θ_in ≤
/// 0.35 over the 28 series (the fit gives 0.048 and 0.30; Beladjine et al.'s bead
/// coefficients 0.87 − 0.72 sin θ, 0.30/sin θ − 0.15 give 0.139 and 0.36 and fail), at
/// 3 m/s on a flat bed and on a bed tilted by 10° (the law is in the bed's frame).
#[test]
fn rebound_restitution_matches_measured_sand_impacts() {
    let p = SandParams::default();
    let k = KernelParams::new(&p, 0.0);
    for tilt in [0f32, 10.0] {
        let t = tilt.to_radians();
        let n = [-t.sin(), 0.0, t.cos()];
        let (mut se, mut sz) = (0.0f64, 0.0f64);
        for &(th_in, th_out, e_meas) in &SAND_IMPACTS {
            // Impact at th_in to a stoss slope rising downwind by `tilt`.
            let a = th_in.to_radians() - t;
            let v = [3.0 * a.cos(), 0.0, -3.0 * a.sin()];
            let vn = kernel::dot(v, n);
            let o = (0..1000u32)
                .find_map(|key| match passes::literature_impact(&k, v, n, key, 1, false).0 {
                    Impact::Rebound(o) => Some(o),
                    _ => None,
                })
                .expect("a 3 m/s impact rebounds within 1000 draws");
            let e = kernel::length(o) / 3.0;
            let ez = kernel::dot(o, n) / -vn;
            let ez_meas = e_meas * th_out.to_radians().sin() / th_in.to_radians().sin();
            se += ((e - e_meas) as f64).powi(2);
            sz += ((ez - ez_meas) as f64).powi(2);
        }
        let (re, rz) = ((se / 28.0).sqrt(), (sz / 28.0).sqrt());
        println!("bed tilted {tilt}°: rms e {re:.3}, rms e_z {rz:.3} over 28 sand-impact series");
        assert!(re <= 0.06, "tilt {tilt}: rms e {re}");
        assert!(rz <= 0.35, "tilt {tilt}: rms e_z {rz}");
    }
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
