//! Fields as entities: several fields in one app, placed by their transforms.

use super::*;
use bevy::prelude::{ChildOf, Quat, Transform, Vec3};
use bevy_aeolian::plugin::{FieldFrame, Plant};

/// Two fields in one app — one moved, one rotated 90° about the up axis and scaled 2× —
/// each with plants (free in the world, or children of their field) give beds and counters
/// bit for bit equal to each field run alone at the origin: a field's transform places it
/// without changing its physics, and the fields do not see each other's plants.
pub fn fields_are_entities_with_transforms() {
    let mut pa = small(48, 32, 0.45);
    pa.seed = 3;
    let mut pb = small(32, 40, 0.42);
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
