//! Open edges (issue 13 item 4): grains that fly out are gone, an upwind inflow comes in,
//! avalanches stop at the edge, and every quantum is accounted for:
//! bed + airborne = initial + inflow − outflow.

use super::flat_bed;
use aeolian_model::*;

fn open(w: u32, h: u32, u: f64, dir: f64, inflow: f64) -> SandParams {
    let mut p = SandParams { width: w, height: h, friction_velocity_m_s: u, wind_direction_deg: dir, max_particles: 32768, ..Default::default() };
    p.advanced.edges = Edges::Open;
    p.advanced.inflow_flux_kg_m_s = inflow;
    p
}

/// Mean sand change (quanta per cell) of the columns with x in [x0, x1).
fn column_change(before: &SandBed, after: &SandBed, x0: u32, x1: u32) -> f64 {
    let (w, h) = (before.width, before.height);
    let mut sum = 0i64;
    for y in 0..h {
        for x in x0..x1 {
            let i = (y * w + x) as usize;
            sum += (after.sand_q[i] - before.sand_q[i]) as i64;
        }
    }
    sum as f64 / ((x1 - x0) * h) as f64
}

#[test]
fn open_edges_account_for_every_quantum_in_any_wind() {
    for (dir, inflow) in [(0.0, 0.01), (37.0, 0.01), (90.0, 0.003), (180.0, 0.0), (251.0, 0.02)] {
        let p = open(48, 32, 0.4, dir, inflow);
        let bed = flat_bed(48, 32, 20_000, 3);
        let run = || {
            let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
            for _ in 0..6 {
                sim.run_steps(100);
                assert_eq!(sim.total_sand() as i64, bed.total_sand() as i64 + sim.net_inflow(), "wind {dir}°: sand not accounted at step {}", sim.step);
                assert_eq!(sim.nonfinite_now(), 0);
            }
            sim
        };
        let a = run();
        assert!(a.counters.outflow > 100, "wind {dir}°: nothing left the field: {:?}", a.counters);
        if inflow > 0.0 {
            // The count per step is the expected number with stochastic rounding of its fraction.
            let expected = p.inflow_grains_per_step() * 600.0;
            let got = (a.counters.inflow + a.counters.throttled) as f64;
            assert!((got - expected).abs() < 4.0 * expected.sqrt() + 1.0, "wind {dir}°: {got} incoming vs {expected:.0} expected");
        } else {
            assert_eq!(a.counters.inflow, 0);
        }
        let b = run();
        assert_eq!(a.bed, b.bed, "wind {dir}°: not deterministic");
        assert_eq!(a.counters, b.counters);
    }
}

/// With no inflow the flux grows from zero at the upwind edge (the saturation length), so it
/// is lower near the upwind edge than downwind, and the upwind strip loses sand.
#[test]
fn without_inflow_the_flux_grows_from_the_upwind_edge() {
    let mut p = open(200, 12, 0.4, 0.0, 0.0);
    p.advanced.sand_quantum_m = 4e-6;
    let bed = flat_bed(200, 12, 5_000, 5);
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.run_steps(1000);
    let mut prof = analysis::flux_profile::FluxProfile::new(sim.kernel(), 0.1);
    for _ in 0..150 {
        sim.run_steps(10);
        prof.sample(&sim.particles);
    }
    let q = prof.flux(p.quantum_mass_kg());
    let first = q[0].1;
    let last = q[q.len() / 2..].iter().map(|v| v.1).sum::<f64>() / (q.len() - q.len() / 2) as f64;
    let up = column_change(&bed, &sim.bed, 0, 20);
    println!("q first 10 cm {first:.2e}, downwind half {last:.2e} kg/m/s; upwind strip {up:.1} quanta/cell; outflow {}", sim.counters.outflow);
    assert!(last > 0.0 && first < 0.5 * last, "flux does not grow downwind: {q:?}");
    assert!(sim.net_inflow() < 0, "sand must leave");
    assert_eq!(sim.total_sand() as i64, bed.total_sand() as i64 + sim.net_inflow());
}

/// The same field, periodic and open: a periodic field loses nothing and its upwind columns
/// erode no more than the rest (no edge); the open one loses sand at the upwind edge.
#[test]
fn periodic_fields_have_no_upwind_edge() {
    let mut p = open(96, 16, 0.4, 0.0, 0.0);
    p.advanced.edges = Edges::Periodic;
    let bed = flat_bed(96, 16, 20_000, 5);
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.run_steps(1500);
    assert_eq!((sim.counters.inflow, sim.counters.outflow), (0, 0));
    assert_eq!(sim.total_sand(), bed.total_sand());
    let up = column_change(&bed, &sim.bed, 0, 16);
    let down = column_change(&bed, &sim.bed, 48, 96);
    assert!((up - down).abs() < 20.0, "periodic: upwind {up} vs downwind {down}");
}

#[test]
fn avalanches_stop_at_an_open_edge() {
    let mut p = open(24, 8, 0.0, 0.0, 0.0);
    p.advanced.collapse_interval_steps = 1;
    p.advanced.collapse_iterations = 8;
    let mut bed = SandBed::uniform(24, 8, 1000);
    for y in 0..8 {
        bed.sand_q[y * 24] = 400_000;
    }
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.relax(500);
    assert_eq!(sim.bed.total_sand(), bed.total_sand());
    assert_eq!(sim.bed.sand_q[23], 1000, "sand crossed the open edge");
    assert!(sim.bed.sand_q[1] > 1000, "the pile did not spread inward");
    // Periodic: the same pile spreads across the edge too.
    p.advanced.edges = Edges::Periodic;
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.relax(500);
    assert!(sim.bed.sand_q[23] > 1000);
}

#[test]
fn inflow_needs_open_edges() {
    let mut p = open(8, 8, 0.4, 0.0, 0.01);
    p.advanced.edges = Edges::Periodic;
    assert_eq!(p.validate().unwrap_err().field, "advanced.inflow_flux_kg_m_s");
    p.advanced.edges = Edges::Open;
    p.advanced.inflow_flux_kg_m_s = -1.0;
    assert_eq!(p.validate().unwrap_err().field, "advanced.inflow_flux_kg_m_s");
}

/// A plant upwind of an open field, outside it, still shelters the cells in its wake; on a
/// periodic field the same position wraps into the field.
#[test]
fn a_plant_beyond_an_open_edge_shelters_the_field() {
    let p = open(64, 32, 0.4, 0.0, 0.0);
    let tussock = PlantSpec { kind: PlantKind::Porous, position_m: (-0.1, 0.16), height_m: 0.1, breadth_m: 0.08, porosity: 0.3, drag_coefficient: None };
    let f = vegetation::bake(&p, std::slice::from_ref(&tussock)).unwrap();
    let row = 16 * 64;
    assert!(f.cells[row + 5][0] < 0.95, "no wake inside the field: {}", f.cells[row + 5][0]);
    assert!(f.plant_of_cell.iter().all(|&c| c < 0), "the footprint lies outside");
    let mut q = p.clone();
    q.advanced.edges = Edges::Periodic;
    let g = vegetation::bake(&q, &[tussock]).unwrap();
    assert!(g.plant_of_cell.iter().any(|&c| c >= 0), "periodic: the plant wraps in");
}

/// The inflow is shared by every entrainment group in turn. On a 256-wide grid group g owns
/// the cells of column g mod 256 in every 16th row; handing incoming grain j always to group j
/// kept groups 0 … N−1 short of slots: most of the inflow was throttled (15 % came in, here)
/// and the rows y ≡ 0 (mod 16) near the edge launched less and stood out as lines (the
/// open-patch render). Now ≥ 90 % of the set inflow comes in, and those rows' mean change
/// differs from the other rows' by less than 3.5 standard errors.
#[test]
fn inflow_leaves_no_row_pattern_near_the_edge() {
    let mut p = open(256, 64, 0.3, 0.0, 0.01);
    p.advanced.sand_quantum_m = 8e-6;
    p.max_particles = 131072; // 32 slots per group, as in the open-patch scene
    let bed = SandBed::uniform(256, 64, 2500);
    let mut sim = CpuSimulation::new(&p, bed.clone()).unwrap();
    sim.run_steps(4000);
    let row = |y: u32| (0..60).map(|x| (sim.bed.sand_q[(y * 256 + x) as usize] - bed.sand_q[(y * 256 + x) as usize]) as f64).sum::<f64>() / 60.0;
    let rows: Vec<f64> = (0..64).map(row).collect();
    let a: Vec<f64> = (0..64).filter(|y| y % 16 == 0).map(|y| rows[y]).collect();
    let b: Vec<f64> = (0..64).filter(|y| y % 16 != 0).map(|y| rows[y]).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (ma, mb) = (mean(&a), mean(&b));
    let sd = (b.iter().map(|r| (r - mb).powi(2)).sum::<f64>() / (b.len() - 1) as f64).sqrt();
    let z = (ma - mb) / (sd * (1.0 / a.len() as f64 + 1.0 / b.len() as f64).sqrt());
    println!("rows ≡ 0 mod 16: {ma:.1} quanta, others {mb:.1} ± {sd:.1}: z = {z:.1}; inflow {} throttled {}", sim.counters.inflow, sim.counters.throttled);
    assert!(z.abs() < 3.5, "rows owned by the first groups differ: z = {z:.1}");
    let expected = p.inflow_grains_per_step() * 4000.0;
    assert!(sim.counters.inflow as f64 >= 0.9 * expected, "{} of {expected:.0} incoming grains came in", sim.counters.inflow);
    assert_eq!(sim.total_sand() as i64, bed.total_sand() as i64 + sim.net_inflow());
}

/// The grains coming in across an open edge are a stream already in flight: each enters at a
/// uniform phase of its hop, so about half are descending and their mean height over the bed
/// is 2/3 of their hops' mean apex (∫ 4τ(1 − τ) dτ). Entering all from the bed at the edge,
/// their first landings fell in one band and the bed grew a ridge across the wind (the open
/// patch, ~0.25 m in). Below the fluid threshold, so every grain launched is an incoming one.
#[test]
fn incoming_grains_enter_in_flight_at_every_phase_of_a_hop() {
    for dir in [0.0, 125.0] {
        let p = open(64, 32, 0.15, dir, 0.02);
        let bed = SandBed::uniform(64, 32, 20_000);
        let sim = CpuSimulation::new(&p, bed.clone()).unwrap();
        let k = *sim.kernel();
        assert!(k.launch_prob == 0.0, "u* below the threshold: no aerodynamic launch");
        let surface = bed.surface_q(0) as f32 * k.quantum_m;
        let mut bed = bed;
        let mut parts = vec![Particle::default(); p.max_particles as usize];
        let mut pending = vec![0u32; 3 * bed.cell_count()];
        let fb = feedback::FeedbackState::new(&k);
        let (mut n, mut down, mut height, mut apex) = (0u32, 0u32, 0.0f64, 0.0f64);
        let mut c = Counters::default();
        for step in 0..400 {
            parts.iter_mut().for_each(|g| g.flags = passes::FREE);
            passes::entrain(&k, step, &mut bed, &mut parts, &mut pending, None, true, &fb, &mut c);
            // Just in, a grain's height is still above the bed (advance adds the bed under it).
            for g in parts.iter().filter(|g| g.flags == passes::ENTERING) {
                let h = g.pos[2] as f64;
                let vz = g.vel[2] as f64;
                assert!(h >= -1e-6, "wind {dir}°: an incoming grain below the bed: {h}");
                n += 1;
                down += u32::from(vz < 0.0);
                height += h;
                apex += (vz * vz + 2.0 * k.gravity as f64 * h) / (2.0 * k.gravity as f64);
            }
        }
        let (f_down, ratio) = (down as f64 / n as f64, height / apex);
        println!("wind {dir}°: {n} incoming grains, {:.3} descending, mean height / mean apex {ratio:.3}", f_down);
        assert!(n > 1000 && c.inflow == n as u64, "wind {dir}°: {n} grains, {c:?}");
        assert!((0.45..=0.55).contains(&f_down), "wind {dir}°: {f_down:.3} of the incoming grains descend");
        assert!((0.62..=0.71).contains(&ratio), "wind {dir}°: mean height over mean apex {ratio:.3}");
        // Its first step starts from that height over the bed.
        let mut g = *parts.iter().find(|g| g.flags == passes::ENTERING).expect("an incoming grain");
        let (h, vz) = (g.pos[2], g.vel[2]);
        let mut c = Counters::default();
        passes::advance_one(&k, 400, &bed, &aeolian_model::bed_tiles::BedTiles::of(&bed, true), None, &k.wind_ratio, &mut g, &mut c);
        assert!(g.flags != passes::ENTERING, "wind {dir}°: still entering after its first step");
        let reach = (vz.abs() + k.gravity * k.dt) * k.dt + 1e-5;
        assert!((g.pos[2] - (surface + h)).abs() < reach, "wind {dir}°: first step from {} m (bed {surface} m) to {} m", surface + h, g.pos[2]);
    }
}

/// Over a field with grains in flight, the incoming grains copy them (`passes::inflow_source`,
/// a recycling inflow): the stream that crosses the upwind edge carries the whole spread of
/// the field's hops, not one launch speed (whose first landings stopped at one hop and left a
/// trough there). The grains that cross a line in a given time are those in flight weighted
/// by their speed across it: of equal numbers at 0.5 and 2 m/s down the wind, about 4/5 of the
/// copies are fast ones (1/2 if copied as found), and none of those flying against the wind.
/// On its first step a copy starts from its entry point at the copied grain's height above
/// its own bed.
#[test]
fn incoming_grains_copy_the_stream_in_flight_weighted_by_speed_across_the_edge() {
    for dir in [0.0f64, 125.0] {
        let p = open(64, 32, 0.15, dir, 0.02);
        let mut bed = SandBed::uniform(64, 32, 20_000);
        bed.sand_q[5 * 64 + 40] += 3000; // the copied grain's own bed is not the entry point's
        let sim = CpuSimulation::new(&p, bed.clone()).unwrap();
        let k = *sim.kernel();
        assert!(k.launch_prob == 0.0, "u* below the threshold: no aerodynamic launch");
        let (wx, wy) = (dir.to_radians().cos() as f32, dir.to_radians().sin() as f32);
        let q = k.quantum_m;
        // Group slot j (slot g + j G): j % 8 in 0..3 at 0.5 m/s down the wind, 3..6 at 2 m/s, 6
        // against it, 7 free; 1 cm above the bed, all over cell (40, 5).
        let lift = 0.01f32;
        let at = [40.5 * k.cell_size, 5.5 * k.cell_size, bed.surface_q(5 * 64 + 40) as f32 * q + lift];
        let template: Vec<Particle> = (0..p.max_particles)
            .map(|s| {
                let speed = match (s / k.group_count) % 8 {
                    0..=2 => 0.5,
                    3..=5 => 2.0,
                    6 => -1.0,
                    _ => return Particle::default(),
                };
                Particle { pos: at, flags: passes::AIRBORNE, vel: [speed * wx, speed * wy, 0.3], key: s }
            })
            .collect();
        let mut pending = vec![0u32; 3 * bed.cell_count()];
        let fb = feedback::FeedbackState::new(&k);
        let (mut fast, mut slow, mut against, mut launched) = (0u32, 0u32, 0u32, 0u32);
        let mut c = Counters::default();
        let mut copy = None;
        for step in 0..300 {
            let mut parts = template.clone();
            passes::entrain(&k, step, &mut bed, &mut parts, &mut pending, None, true, &fb, &mut c);
            for g in parts.iter().filter(|g| g.flags == passes::ENTERING_COPY || g.flags == passes::ENTERING) {
                if g.flags == passes::ENTERING {
                    launched += 1;
                    continue;
                }
                let s = g.vel[0] * wx + g.vel[1] * wy;
                if (s - 2.0).abs() < 1e-6 {
                    fast += 1;
                } else if (s - 0.5).abs() < 1e-6 {
                    slow += 1;
                } else {
                    against += 1;
                }
                copy = Some(*g);
            }
        }
        let share = fast as f64 / (fast + slow) as f64;
        println!("wind {dir}°: {fast} fast, {slow} slow, {against} against the wind copied, {launched} launched; fast share {share:.3}");
        assert!(fast + slow > 1000 && against == 0 && launched == 0, "wind {dir}°: {fast} fast, {slow} slow, {against} against, {launched} launched");
        assert!((0.75..=0.85).contains(&share), "wind {dir}°: fast share {share:.3}, not ∝ speed across the edge");
        // Its first step: from the entry point, 1 cm over the bed there.
        let mut g = copy.unwrap();
        let mut c = Counters::default();
        let (vz, plain) = (g.vel[2], bed.surface_q(0) as f32 * q);
        passes::advance_one(&k, 300, &bed, &aeolian_model::bed_tiles::BedTiles::of(&bed, true), None, &k.wind_ratio, &mut g, &mut c);
        assert_eq!(g.flags, passes::AIRBORNE, "wind {dir}°");
        let on_edge = g.pos[0] < 0.05 || g.pos[0] > k.domain_x - 0.05 || g.pos[1] < 0.05 || g.pos[1] > k.domain_y - 0.05;
        assert!(on_edge, "wind {dir}°: first step from the entry point, at {:?}", g.pos);
        let reach = (vz.abs() + k.gravity * k.dt) * k.dt + 1e-5;
        assert!((g.pos[2] - (plain + lift)).abs() < reach, "wind {dir}°: at {} m over a bed at {plain} m (copied 1 cm above its own)", g.pos[2]);
    }
}

/// The incoming grains find grains in flight to copy even where they fill a small part of
/// the pool (`passes::inflow_window`: the slots that hold them, not the whole pool): on a
/// saltating open strip with 1.6 % of a 2¹⁹ pool in flight, at least 95 % of the incoming
/// grains are copies (all of them, measured). Drawn over the whole pool, 36 % found none and
/// fell back to the one-speed launch, and the flux still overshot after the edge
/// (docs/validation.md, "Saturation length").
#[test]
fn incoming_grains_find_grains_to_copy_in_a_mostly_empty_pool() {
    let mut p = open(200, 16, 0.4, 0.0, 0.02);
    p.cell_size_m = 0.01;
    p.grain_diameter_m = 0.0002;
    p.dt_s = 0.004;
    p.max_particles = 1 << 19;
    p.advanced.sand_quantum_m = 4e-6;
    p.advanced.feedback_tile_m = 0.25;
    let bed = SandBed::uniform(200, 16, 20_000);
    let mut sim = CpuSimulation::new(&p, bed).unwrap();
    let k = *sim.kernel();
    let (mut copies, mut launched, mut airborne) = (0u64, 0u64, 0u64);
    for round in 0..20u32 {
        sim.run_steps(100);
        let mut parts = sim.particles.clone();
        let mut bed = sim.bed.clone();
        let mut pending = vec![0u32; 3 * bed.cell_count()];
        let mut c = Counters::default();
        airborne += parts.iter().filter(|g| g.flags == passes::AIRBORNE).count() as u64;
        passes::entrain(&k, 2000 + round, &mut bed, &mut parts, &mut pending, None, true, &sim.feedback, &mut c);
        copies += parts.iter().filter(|g| g.flags == passes::ENTERING_COPY).count() as u64;
        launched += parts.iter().filter(|g| g.flags == passes::ENTERING).count() as u64;
    }
    let share = copies as f64 / (copies + launched) as f64;
    println!("{:.1} % of the pool in flight; {copies} copies, {launched} launched: {:.3} copied", 100.0 * airborne as f64 / (20.0 * p.max_particles as f64), share);
    assert!(copies + launched > 200, "{copies} copies, {launched} launched");
    assert!(share >= 0.95, "only {share:.3} of the incoming grains found a grain in flight to copy");
}
