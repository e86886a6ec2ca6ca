//! # bevy_aeolian
//!
//! Wind-blown sand on the GPU for Bevy 0.19: saltation, deposition/splash and conservative
//! avalanching as compute passes in the `RenderGraph` schedule, with exact integer sand
//! conservation. The CPU twin of every pass lives in the `aeolian_model` crate. [`render`]
//! draws the field (terrain material, grain streaks, plant visuals); [`editor`] is the
//! in-game editor (its egui windows behind the `editor` feature).
//!
//! ```text
//! let scene = aeolian_model::Scene::load(Path::new("assets/scenes/demo1_ripples.ron"))?;
//! App::new()
//!     .add_plugins((DefaultPlugins, AeolianPlugin, SandRenderPlugin))
//!     .insert_resource(SandField::from_scene(&scene, Path::new("assets/scenes"))?)
//!     .run();
//! ```

pub mod editor;
pub mod gpu;
pub mod headless;
pub mod plugin;
pub mod render;

pub use aeolian_model;

pub mod prelude {
    pub use crate::plugin::{AeolianPlugin, Plant, Sand, SandClock, SandPacing, SandPassProfile, SandField, SandHeights, SandReadbackRequest, SandStats, SandStatus, SandSystems, SandTextures, SandVegetation};
    pub use crate::render::{PlantStyle, SandMaterial, SandOverlay, SandParticleMaterial, SandRenderPlugin, SandRenderSettings, SandSurface, SandTerrainExt};
    pub use aeolian_model::{PlantKind, PlantSpec};
    pub use aeolian_model::{SandBed, SandParams, Scene};
}
