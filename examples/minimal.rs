//! The smallest game with sand: a field from an embedded demo scene, a camera, a sun, one
//! plant — and a footprint wherever the sand is queried.
//! `cargo run --release --example minimal`

use bevy::prelude::*;
use bevy_aeolian::prelude::*;

fn main() {
    App::new()
        .add_plugins((DefaultPlugins, AeolianPlugin, SandRenderPlugin))
        .add_systems(Startup, setup)
        .add_systems(Update, step_on_the_sand)
        .run();
}

fn setup(mut commands: Commands, assets: Res<AssetServer>) {
    // A 32 cm patch of Demo 1's ripples; the scene's own plants come with it.
    let field = commands.spawn((SandSceneField(assets.load(embedded_scene("demo1_ripples.ron"))), Transform::IDENTITY)).id();
    // One more plant, a child of the field (its Transform is in field metres).
    let (tussock, at) = Plant::from_spec(&PlantSpec { kind: PlantKind::Porous, position_m: (0.1, 0.16), height_m: 0.03, breadth_m: 0.04, porosity: 0.4, drag_coefficient: None });
    commands.spawn((tussock, at, ChildOf(field)));
    commands.spawn(bevy_aeolian::render::sun(15.0, 0.0, 15_000.0));
    commands.spawn((Camera3d::default(), Transform::from_xyz(0.16, 0.18, 0.45).looking_at(Vec3::new(0.16, 0.0, 0.16), Vec3::Y)));
}

/// Every second, a footprint where the sand is at the middle of the field.
fn step_on_the_sand(time: Res<Time>, sand: SandQuery, mut edits: MessageWriter<SandEdit>, mut last: Local<f32>) {
    if time.elapsed_secs() - *last < 1.0 {
        return;
    }
    *last = time.elapsed_secs();
    let x = 0.05 + 0.025 * (time.elapsed_secs() % 9.0);
    if let Some(h) = sand.height_at(Vec3::new(x, 0.0, 0.22)) {
        edits.write(SandEdit::footprint(Vec3::new(x, h, 0.22), 0.01, 0.002));
    }
}
