//! Fields as entities: several fields in one app, placed by their transforms.

use super::*;
use bevy::prelude::{ChildOf, Quat, Transform, Vec3};
use bevy_aeolian::plugin::{FieldFrame, Plant};

/// Two fields in one app — one moved, one rotated 90° about the up axis and scaled 2× —
/// each with plants (free in the world, or children of their field) give beds and counters
/// bit for bit equal to each field run alone at the origin: a field's transform places it
/// without changing its physics, and the fields do not see each other's plants.
pub fn fields_are_entities_with_transforms() {
    // On these small periodic fields the plants are a dense lattice (λ = Σ b h / A = 0.20 and
    // 0.17, capped at 0.1: Raupach's partition leaves the sand R_t = 0.44 of u*), so the wind
    // is strong enough for u* R_t to stay above the threshold (0.178 m/s).
    let mut pa = small(48, 32, 0.8);
    pa.seed = 3;
    let mut pb = small(32, 40, 0.75);
    pb.seed = 9;
    pb.wind_direction_deg = 30.0;
    let bed_a = rough_bed(48, 32, 20_000, 100, 7);
    let bed_b = rough_bed(32, 40, 15_000, 80, 8);
    let plants_a = vec![plant(PlantKind::Porous, 0.15, 0.1, 0.12, 0.1, 0.4), plant(PlantKind::Trunk, 0.3, 0.2, 0.3, 0.06, 0.0)];
    let plants_b = vec![plant(PlantKind::Porous, 0.1, 0.15, 0.1, 0.12, 0.5), plant(PlantKind::Trunk, 0.22, 0.28, 0.2, 0.05, 0.0)];
    let (steps, substeps) = (300, 50);
    let alone_a = gpu_run_with_plants(&pa, &bed_a, &plants_a, steps, substeps);
    let alone_b = gpu_run_with_plants(&pb, &bed_b, &plants_b, steps, substeps);
    assert!(alone_a.counters.launches > 0 && alone_b.counters.launches > 0, "nothing moved");
    assert!(alone_a.counters.plant_collisions + alone_b.counters.plant_collisions > 0, "no plant was hit");

    let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: substeps, ..Default::default() }).unwrap_or_else(|e| panic!("{e}"));
    let at_a = Transform::from_xyz(3.0, 0.5, -2.0);
    let at_b = Transform::from_xyz(-5.0, 0.0, 1.0).with_rotation(Quat::from_rotation_y(std::f32::consts::FRAC_PI_2)).with_scale(Vec3::splat(2.0));
    let a = headless::spawn_field(&mut app, SandField { params: pa.clone(), initial_bed: bed_a.clone() }, at_a);
    let b = headless::spawn_field(&mut app, SandField { params: pb.clone(), initial_bed: bed_b.clone() }, at_b);
    // A's plants stand free in the world; B's first plant is a child of B (field metres), its
    // second stands free at B's world point (through the rotation and the scale).
    let frame_a = FieldFrame::new(&SandField { params: pa.clone(), initial_bed: bed_a.clone() }, &at_a.into());
    let frame_b = FieldFrame::new(&SandField { params: pb.clone(), initial_bed: bed_b.clone() }, &at_b.into());
    for s in &plants_a {
        let (plant, local) = Plant::from_spec(s);
        app.world_mut().spawn((plant, Transform::from_translation(frame_a.to_world(local.translation))));
    }
    let (plant0, local0) = Plant::from_spec(&plants_b[0]);
    app.world_mut().spawn((plant0, local0, ChildOf(b)));
    let (plant1, local1) = Plant::from_spec(&plants_b[1]);
    app.world_mut().spawn((plant1, Transform::from_translation(frame_b.to_world(local1.translation))));
    for _ in 0..3 {
        headless::frame(&mut app);
    }
    for e in [a, b] {
        assert!(matches!(headless::status_of(&app, e), SandStatus::Running { .. }), "{:?}", headless::status_of(&app, e));
    }
    let veg = |e| app.world().get::<bevy_aeolian::plugin::SandVegetation>(e).expect("vegetation").plants.clone();
    assert_eq!(veg(a), { let mut v = plants_a.clone(); v.sort_by(|x, y| x.position_m.partial_cmp(&y.position_m).unwrap()); v }, "field A's plants in its coordinates");
    assert_eq!(veg(b).len(), 2, "field B owns both of its plants");
    headless::run_steps(&mut app, steps, |_| {}).unwrap();
    let (sa, sb) = (headless::read_heights_of(&mut app, a).unwrap(), headless::read_heights_of(&mut app, b).unwrap());
    let (ca, cb) = (headless::stats_of(&app, a).stats.counters, headless::stats_of(&app, b).stats.counters);
    println!("    A: {} launches, {} plant hits; B: {} launches, {} plant hits", ca.launches, ca.plant_collisions, cb.launches, cb.plant_collisions);
    assert_eq!(ca, alone_a.counters, "field A's counters differ from A alone");
    assert_eq!(cb, alone_b.counters, "field B's counters differ from B alone");
    assert!(sa == alone_a.sand_q, "field A's bed differs from A alone");
    assert!(sb == alone_b.sand_q, "field B's bed differs from B alone");
    // Despawning a field stops it and leaves the other running.
    app.world_mut().despawn(a);
    headless::run_steps(&mut app, 50, |_| {}).unwrap();
    assert_eq!(headless::fields(&app), vec![b]);
}

/// `SandQuery` on a moved, rotated (30°) and scaled (1.5×) field with a plant, wind feedback
/// and grains flying: heights, sand depths and normals at world points agree with the
/// read-back bed through the CPU twin's surface rule within one quantum; the copy it reads
/// is at most two frames old while the sand runs; the wind points along the field's wind in
/// the world, is slowed by the grains (feedback) most near the bed, and in the plant's lee;
/// outside the footprint
/// there is no answer. No drawing plugin in the app.
pub fn sand_query_matches_the_bed() {
    use bevy::ecs::system::RunSystemOnce;
    use bevy_aeolian::query::{SandQuery, SandQueryCache};
    let (w, h) = (48, 40);
    let mut p = small(w, h, 0.45);
    p.max_particles = 16384;
    p.wind_direction_deg = 20.0;
    let mut bed = rough_bed(w, h, 20_000, 60, 11);
    let ramp = (0.05 * p.cell_size_m / p.advanced.sand_quantum_m).round() as i32; // slope 0.05 along x
    for (i, s) in bed.sand_q.iter_mut().enumerate() {
        *s += (i as u32 % w) as i32 * ramp;
    }
    let substeps = 20;
    let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: substeps, ..Default::default() }).unwrap_or_else(|e| panic!("{e}"));
    let at = Transform::from_xyz(2.0, 1.0, -1.0).with_rotation(Quat::from_rotation_y(30f32.to_radians())).with_scale(Vec3::splat(1.5));
    let field = SandField { params: p.clone(), initial_bed: bed.clone() };
    let frame = FieldFrame::new(&field, &at.into());
    let e = headless::spawn_field(&mut app, field, at);
    let tussock = plant(PlantKind::Porous, 0.12, 0.2, 0.08, 0.08, 0.3);
    let (pl, local) = Plant::from_spec(&tussock);
    app.world_mut().spawn((pl, local, ChildOf(e)));
    for _ in 0..3 {
        headless::frame(&mut app);
    }
    assert!(matches!(headless::status_of(&app, e), SandStatus::Running { .. }));
    let sample = |app: &mut bevy::app::App, pt: Vec3| app.world_mut().run_system_once(move |q: SandQuery| q.sample(pt)).expect("query runs");
    // Running: a query keeps the copy fresh.
    headless::run_steps(&mut app, 400, |_| {}).unwrap();
    app.world_mut().resource_mut::<bevy_aeolian::plugin::SandClock>().remaining_steps = None;
    let mut worst = 0;
    let pt = frame.to_world(Vec3::new(0.2, 0.0, 0.2));
    for n in 0..10 {
        let s = sample(&mut app, pt).expect("a point of the field");
        let steps = app.world().get::<bevy_aeolian::plugin::SandFieldTime>(e).unwrap().steps;
        // The first query of a field nobody asked about answers from its last copy (its
        // `step` says how old) and starts the readbacks (a whole-bed copy first, since none
        // was taken since the start): two frames later the answers are fresh.
        if n >= 3 {
            worst = worst.max(steps - s.step);
        }
        headless::frame(&mut app);
    }
    let cache = app.world().get::<SandQueryCache>(e).unwrap();
    println!("    answers at most {worst} steps ({:.1} frames) old while running; {} cells read back per frame (of {})", worst as f64 / substeps as f64, cache.point_cells_read, w * h);
    assert!(worst <= 2 * substeps as u64, "the answer is {worst} steps old");
    assert!(cache.point_cells_read > 0 && cache.point_cells_read <= 5, "a point query should read back its few cells, read {}", cache.point_cells_read);
    // Paused: the copy equals the bed.
    app.world_mut().resource_mut::<bevy_aeolian::plugin::SandClock>().remaining_steps = Some(0);
    for _ in 0..3 {
        headless::frame(&mut app);
    }
    let st = headless::stats_of(&app, e);
    let k = st.setup.as_ref().unwrap().kernel;
    assert!(st.stats.counters.airborne() > 100, "grains should be flying: {}", st.stats.counters.airborne());
    let mut gpu_bed = bed.clone();
    gpu_bed.sand_q = headless::read_heights_of(&mut app, e).unwrap();
    headless::frame(&mut app);
    let q = k.quantum_m * 1.5;
    for j in 0..9 {
        for i in 0..11 {
            let (x, y) = (0.02 + 0.043 * i as f32, 0.01 + 0.047 * j as f32);
            let s = sample(&mut app, frame.to_world(Vec3::new(x, 0.3, y))).expect("a point of the field");
            assert_eq!(s.field, e);
            assert!((s.field_point - Vec3::new(x, 0.3, y)).length() < 1e-5, "world → field → world");
            // The point as the query resolved it (the bilinear gradient jumps across the
            // lines through cell centres, so a round-off there picks the other side).
            let (x, y) = (s.field_point.x, s.field_point.z);
            let (zs, gx, gy) = passes::surface_grad(&k, &gpu_bed, x, y);
            let want = frame.to_world(Vec3::new(x, zs, y)).y;
            assert!((s.surface.y - want).abs() <= q, "height at ({x}, {y}): {} vs {want}", s.surface.y);
            // Flat bedrock at 0: the sand depth is the surface height.
            assert!((s.sand_depth_m - zs * 1.5).abs() <= q, "sand depth at ({x}, {y}): {} vs {}", s.sand_depth_m, zs * 1.5);
            let n = frame.direction_to_world(Vec3::new(-gx, 1.0, -gy)).normalize();
            assert!(s.normal.dot(n) > 0.9999, "normal at ({x}, {y})");
        }
    }
    // The ramp tilts the normal against world x rotated by 30°.
    let n = sample(&mut app, frame.to_world(Vec3::new(0.3, 0.0, 0.3))).unwrap().normal;
    let downhill = frame.direction_to_world(Vec3::new(-1.0, 0.0, 0.0)).normalize();
    assert!(n.dot(downhill) > 0.03, "the normal leans downhill (slope 0.05): {n:?}");
    // Wind: along the field's wind in the world; feedback and plant shelter lower it.
    // Field m/s at height z above the bed the grains measure from (a field metre is 1.5 m).
    let wind_at = |app: &mut bevy::app::App, x: f32, y: f32, z: f32| {
        let zb = passes::env_of(&k, &gpu_bed, None, passes::cell_of(&k, [x, y, 0.0])).z_bed;
        sample(app, frame.to_world(Vec3::new(x, zb + z, y))).unwrap().wind / 1.5
    };
    let dir = (p.wind_direction_deg as f32).to_radians();
    let along = frame.direction_to_world(Vec3::new(dir.cos(), 0.0, dir.sin())).normalize();
    // SandQuery reads the main world's copy of the wind field (baked on a worker thread).
    bevy_aeolian::cpu_wind_bake::finish_cpu_bakes(app.world_mut());
    let u_open_low = wind_at(&mut app, 0.4, 0.05, 0.01);
    let u_open_high = wind_at(&mut app, 0.4, 0.05, 0.3);
    assert!(u_open_low.normalize().dot(along) > 0.999, "wind direction {u_open_low:?} vs {along:?}");
    let z0 = k.z0 as f64;
    let log = |z: f64| aeolian_model::physics::log_wind(p.friction_velocity_m_s, z0, z) as f32;
    println!("    wind at 1 cm {:.3} m/s (log profile {:.3}), at 30 cm {:.3} ({:.3})", u_open_low.length(), log(0.01), u_open_high.length(), log(0.3));
    assert!(u_open_low.length() < 0.97 * log(0.01), "the grains should slow the near-bed wind");
    assert!(u_open_high.length() / log(0.3) > u_open_low.length() / log(0.01), "the grains' deficit is largest near the bed");
    // 1.5 plant heights downwind of the tussock at half its height, against a spot upwind
    // (on this 48 cm periodic field a wake reaches at most half the width downwind).
    let (px, py) = (0.12, 0.2);
    let lee = wind_at(&mut app, px + dir.cos() * 0.12, py + dir.sin() * 0.12, 0.04).length();
    let upwind = wind_at(&mut app, px - dir.cos() * 0.08, py - dir.sin() * 0.08, 0.04).length();
    println!("    plant lee {lee:.3} m/s vs upwind {upwind:.3} m/s at 4 cm");
    assert!(lee < 0.9 * upwind, "the plant's lee should be sheltered");
    // Outside the footprint: nothing.
    assert!(sample(&mut app, frame.to_world(Vec3::new(-0.05, 0.0, 0.2))).is_none());
    assert!(sample(&mut app, frame.to_world(Vec3::new(0.2, 0.0, 0.41))).is_none());
    // The field moves with its child plant: no re-bake, and the query follows it.
    let baked = app.world().get::<bevy_aeolian::plugin::SandVegetation>(e).unwrap().generation;
    let h0 = sample(&mut app, frame.to_world(Vec3::new(0.3, 0.0, 0.3))).unwrap().surface.y;
    app.world_mut().get_mut::<Transform>(e).unwrap().translation.y += 2.0;
    headless::frame(&mut app);
    headless::frame(&mut app);
    assert_eq!(app.world().get::<bevy_aeolian::plugin::SandVegetation>(e).unwrap().generation, baked, "moving a field with only child plants re-baked it");
    let h1 = sample(&mut app, frame.to_world(Vec3::new(0.3, 0.0, 0.3)) + Vec3::Y * 2.0).unwrap().surface.y;
    assert!((h1 - h0 - 2.0).abs() < 1e-4, "the surface moved {} with the field, not 2 m", h1 - h0);
}

#[derive(bevy::prelude::Resource, Default)]
struct FieldEvents(Vec<bevy_aeolian::edits::SandFieldEvent>);

fn collect_events(mut r: bevy::prelude::MessageReader<bevy_aeolian::edits::SandFieldEvent>, mut log: bevy::prelude::ResMut<FieldEvents>) {
    log.0.extend(r.read().cloned());
}

/// `SandEdit` messages on a moved, rotated and scaled field: a crater, a footprint and a
/// track in one frame, a second crater overlapping the first (deferred a frame), sand added
/// and removed — the GPU bed equals the CPU twin (`edit::apply_moves`, `sculpt::apply_sculpt`)
/// bit for bit on a still field, the stats count what moved, was added and removed, and
/// with grains flying the balance bed + airborne = initial + added − removed holds exactly.
/// An edit off every field is refused with a message; a field's start is announced.
pub fn sand_edits_conserve_and_match_cpu() {
    use aeolian_model::edit::{self as ed, EditGrid};
    use aeolian_model::sculpt::{apply_sculpt, brush_delta, merge_deltas, Brush, BrushMode};
    use bevy_aeolian::edits::{SandEdit, SandEditKind, SandFieldEvent};
    let (w, h) = (64, 48);
    let at = Transform::from_xyz(-1.0, 0.2, 3.0).with_rotation(Quat::from_rotation_y(-0.7)).with_scale(Vec3::splat(2.0));
    for u_star in [0.1, 0.45] {
        let mut p = small(w, h, u_star);
        p.max_particles = 16384;
        let bed = rough_bed(w, h, 4000, 300, 5);
        let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: 20, ..Default::default() }).unwrap_or_else(|e| panic!("{e}"));
        app.init_resource::<FieldEvents>().add_systems(bevy::prelude::Update, collect_events);
        let field = SandField { params: p.clone(), initial_bed: bed.clone() };
        let frame = FieldFrame::new(&field, &at.into());
        let e = headless::spawn_field(&mut app, field, at);
        for _ in 0..3 {
            headless::frame(&mut app);
        }
        let world = |x: f32, y: f32| frame.to_world(Vec3::new(x, 0.0, y));
        // Sizes in world metres: the field is scaled 2×.
        let edits = [
            SandEdit::crater(world(0.15, 0.15), 2.0 * 0.05, 2.0 * 0.005),
            SandEdit::footprint(world(0.45, 0.12), 2.0 * 0.03, 2.0 * 0.002),
            SandEdit::track(world(0.1, 0.36), world(0.5, 0.4), 2.0 * 0.02, 2.0 * 0.001),
            SandEdit::crater(world(0.2, 0.17), 2.0 * 0.04, 2.0 * 0.004),
            SandEdit { field: None, kind: SandEditKind::Add { center: world(0.55, 0.3), radius_m: 2.0 * 0.04, depth_m: 2.0 * 0.003 } },
            SandEdit { field: Some(e), kind: SandEditKind::Remove { center: world(0.3, 0.3), radius_m: 2.0 * 0.03, depth_m: 2.0 * 0.02 } },
            SandEdit::crater(Vec3::new(100.0, 0.0, 100.0), 0.1, 0.01),
            SandEdit::crater(world(0.3, 0.2), f32::NAN, 0.01),
        ];
        for ed in edits {
            app.world_mut().write_message(ed);
        }
        let st0 = headless::stats_of(&app, e);
        headless::run_steps(&mut app, 100, |_| {}).unwrap();
        let gpu = headless::read_heights_of(&mut app, e).unwrap();
        let st = headless::stats_of(&app, e);
        let log = &app.world().resource::<FieldEvents>().0;
        assert!(log.iter().any(|m| matches!(m, SandFieldEvent::Started { field, .. } if *field == e)), "{log:?}");
        assert_eq!(log.iter().filter(|m| matches!(m, SandFieldEvent::EditRefused { .. })).count(), 2, "{log:?}");
        // The CPU twin: the same conversions, frame 1 = sculpt + the three disjoint moves,
        // frame 2 = the overlapping crater.
        let to_field = |v: Vec3| {
            let l = frame.to_field(v);
            (l.x as f64, l.z as f64)
        };
        // World sizes back to field metres as the plugin does (the transform's scale, in f32).
        let scale = frame.direction_to_world(Vec3::X).length() as f64;
        let s = |m: f32| (2.0 * m) as f64 / scale;
        let grid = EditGrid::of(&p);
        let m1 = ed::crater(&grid, to_field(world(0.15, 0.15)), s(0.05), s(0.005));
        let m2 = ed::footprint(&grid, to_field(world(0.45, 0.12)), s(0.03), s(0.002));
        let m3 = ed::track(&grid, to_field(world(0.1, 0.36)), to_field(world(0.5, 0.4)), s(0.02), s(0.001));
        let m4 = ed::crater(&grid, to_field(world(0.2, 0.17)), s(0.04), s(0.004));
        assert!(ed::moves_overlap(&m1, &m4) && !ed::moves_overlap(&m1, &m2) && !ed::moves_overlap(&m2, &m3));
        let flat = SandBed::uniform(w, h, 0);
        let q = p.advanced.sand_quantum_m;
        let add = brush_delta(&flat, p.cell_size_m, q, &Brush { mode: BrushMode::Raise, center_m: to_field(world(0.55, 0.3)), radius_m: s(0.04), amount_m: s(0.003) });
        let remove = brush_delta(&flat, p.cell_size_m, q, &Brush { mode: BrushMode::Lower, center_m: to_field(world(0.3, 0.3)), radius_m: s(0.03), amount_m: s(0.02) });
        let sculpt = merge_deltas(&[add, remove].concat());
        let m = st.setup.as_ref().unwrap().kernel.quanta_per_grain as i64;
        let added = st.stats.sculpt_added - st0.stats.sculpt_added;
        let removed = st.stats.sculpt_removed - st0.stats.sculpt_removed;
        println!("    u* {u_star}: moved {} quanta, added {added}, removed {removed}", st.stats.edit_moved);
        assert!(st.stats.edit_moved > 0 && added > 0 && removed > 0);
        if u_star < 0.2 {
            assert_eq!(st.stats.counters.launches, 0, "below threshold the field is still");
            // Edits gentler than the angle of repose: no avalanche, so the twin needs none.
            assert_eq!(st.stats.counters.collapse_moved, 0, "an edit was steeper than the repose angle");
            let mut cpu = bed.clone();
            let applied = apply_sculpt(&mut cpu, &sculpt);
            let moved = ed::apply_moves(&mut cpu, &[m1, m2, m3]) + ed::apply_moves(&mut cpu, &[m4]);
            assert_eq!((added, removed), (applied.added, applied.removed), "sculpt counts");
            assert_eq!(st.stats.edit_moved, moved, "quanta moved");
            assert!(gpu == cpu.sand_q, "GPU bed differs from the CPU twin in {} cells", gpu.iter().zip(&cpu.sand_q).filter(|(a, b)| a != b).count());
        }
        if u_star > 0.2 {
            assert!(st.stats.counters.launches > 1000, "grains should fly: {:?}", st.stats.counters);
        }
        let airborne = st.stats.counters.airborne() as i64 * m;
        let total: i64 = gpu.iter().map(|&v| v as i64).sum();
        assert_eq!(total + airborne, bed.total_sand() as i64 + added as i64 - removed as i64, "u* {u_star}: sand balance");
    }
}

/// Scene files as assets: an embedded demo scene (`embedded://bevy_aeolian/scenes/…`) loads
/// through the asset server, starts a field on the entity that asked for it with the
/// file's settings, bed and plants (children of the field), equal to the same file read
/// from disk.
pub fn embedded_scene_assets_start_fields() {
    use bevy::prelude::AssetServer;
    use bevy_aeolian::scene_asset::{embedded_scene, SandScene, SandSceneField};
    let mut app = headless::build_app(&HeadlessOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    for name in ["trunk_and_tussock.ron", "demo4_vegetation_cover.ron"] {
        let handle: bevy::prelude::Handle<SandScene> = app.world().resource::<AssetServer>().load(embedded_scene(name));
        let e = app.world_mut().spawn((SandSceneField(handle), Transform::from_xyz(10.0, 0.0, 0.0))).id();
        let ok = headless::frames_until(&mut app, 200, |a| matches!(headless::status_of(a, e), SandStatus::Running { .. }));
        assert!(ok, "{name}: {:?}", headless::status_of(&app, e));
        let disk = Scene::load(std::path::Path::new("assets/scenes").join(name).as_path()).unwrap();
        let want = SandField::from_scene(&disk, std::path::Path::new("assets/scenes")).unwrap();
        let got = app.world().get::<SandField>(e).unwrap();
        assert_eq!(got.params, want.params, "{name}: settings");
        assert!(got.initial_bed == want.initial_bed, "{name}: bed");
        headless::frame(&mut app);
        let veg = app.world().get::<bevy_aeolian::plugin::SandVegetation>(e).unwrap();
        assert_eq!(veg.plants.len(), disk.plants.len(), "{name}: plants");
        assert!(app.world().get::<SandSceneField>(e).is_none());
    }
}
