//! # bevy_aeolian
//!
//! Wind-blown sand on the GPU for Bevy 0.19: saltation, deposition/splash and conservative
//! avalanching as compute passes in the `RenderGraph` schedule, with exact integer sand
//! conservation. The CPU twin of every pass lives in the `aeolian_model` crate. [`render`]
//! draws the field (terrain material, grain streaks, plant visuals); [`editor`] is the
//! in-game editor (its egui windows behind the `editor` feature).
//!
//! A field is an entity: its [`plugin::SandField`] component holds the settings and the
//! initial bed, its `Transform` places it in the world, and its status, stats and readbacks
//! are components beside them. Any number of fields can run in one world.
//!
//! ```text
//! let scene = aeolian_model::Scene::load(Path::new("assets/scenes/demo1_ripples.ron"))?;
//! let mut app = App::new();
//! app.add_plugins((DefaultPlugins, AeolianPlugin, SandRenderPlugin));
//! app.world_mut().spawn((SandField::from_scene(&scene, Path::new("assets/scenes"))?, Transform::IDENTITY));
//! app.run();
//! ```

#![warn(missing_docs)]

pub mod clock;
pub mod cpu_wind_bake;
#[cfg(feature = "render")]
pub mod editor;
pub mod edits;
pub mod gpu;
#[cfg(feature = "headless")]
pub mod headless;
pub mod plugin;
pub mod query;
#[cfg(feature = "render")]
pub mod render;
pub mod scene_asset;
pub mod wind_bake;
#[cfg(test)]
mod wgsl_consts;

pub use aeolian_model;

/// The types a game uses, in one import.
pub mod prelude {
    pub use crate::plugin::{AeolianPlugin, FieldFrame, Plant, Sand, SandClock, SandFieldTime, SandPacing, SandPassProfile, SandField, SandHeights, SandReadbackRequest, SandRetune, SandSculpt, SandStats, SandStatus, SandSystems, SandTextures, SandVegetation};
    pub use crate::edits::{SandEdit, SandEditKind, SandFieldEvent, SandRetuneRequest};
    pub use crate::query::{SandQuery, SandSample};
    pub use crate::scene_asset::{embedded_scene, SandScene, SandSceneField};
    #[cfg(feature = "render")]
    pub use crate::render::{PlantStyle, SandMaterial, SandOverlay, SandParticleMaterial, SandRenderPlugin, SandRenderSettings, SandSurface, SandTerrainExt};
    pub use aeolian_model::{PlantKind, PlantSpec};
    pub use aeolian_model::{SandBed, SandParams, Scene};
}
