//! A scratch game: an embedded demo scene on a moved field, run headless, asked about its sand.

use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use bevy_aeolian::headless::{self, HeadlessOptions};
use bevy_aeolian::prelude::*;

fn main() {
    let mut app = headless::build_app(&HeadlessOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    let scene: Handle<SandScene> = app.world().resource::<AssetServer>().load(embedded_scene("trunk_and_tussock.ron"));
    let field = app.world_mut().spawn((SandSceneField(scene), Transform::from_xyz(5.0, 0.0, -3.0))).id();
    let running = headless::frames_until(&mut app, 300, |a| matches!(headless::status_of(a, field), SandStatus::Running { .. }));
    assert!(running, "the field did not start: {:?}", headless::status_of(&app, field));
    headless::run_steps(&mut app, 200, |_| {}).expect("steps");
    let stats = headless::stats_of(&app, field);
    let h = app.world_mut().run_system_once(|q: SandQuery| q.height_at(Vec3::new(5.3, 0.0, -2.7))).expect("query");
    println!("scratch game: {} grains launched in 200 steps, sand at {h:?} m", stats.stats.counters.launches);
    assert!(stats.stats.counters.launches > 0 && h.is_some());
}
