//! Drawing the sand field: the terrain material ([`terrain`]), airborne grains as streaks
//! ([`particles`]) and plant visuals ([`plants`]). Separate from the simulation plugin: a
//! game can simulate without drawing, or draw with its own meshes and the public materials.
//!
//! [`SandRenderPlugin`] spawns, for every running [`SandField`], one terrain entity and one
//! streak entity as children of the field entity (so they follow its transform), keeps their
//! materials in step with [`SandRenderSettings`], and keeps a CPU copy of each bed
//! ([`SandSurface`] on the field entity, read back every few frames) for culling bounds,
//! plant bases and picking. Heights never travel to the CPU for drawing.

pub mod haze;
pub mod lod;
pub mod look_stats;
pub mod particles;
pub mod plants;
pub mod shade;
pub mod terrain;

use crate::plugin::{FieldFrame, SandField, SandHeights, SandReadbackRequest, SandStats, SandTextures, SandVegetation};
use std::collections::HashMap;
use bevy::asset::RenderAssetUsages;
use bevy::render::render_resource::{Extent3d, TextureDimension, TextureFormat};
use bevy::asset::embedded_asset;
use bevy::camera::primitives::Aabb;
use bevy::camera::visibility::{NoAutoAabb, NoFrustumCulling};
use bevy::light::NotShadowCaster;
use bevy::prelude::*;
pub use particles::{SandParticleMaterial, SandParticleUniform};
pub use plants::{PlantStyle, PlantVisual};
pub use terrain::{clear_sky_illuminance, clear_sky_ratio, sand_base_material, terrain_mesh, terrain_mesh_chunked, SandMaterial, SandOverlay, SandTerrainExt, SandTerrainUniform, CLEAR_SKY_COLOR};

/// Adds the terrain and streak materials, the automatic terrain/streak entities and plant
/// visuals. Needs [`crate::plugin::AeolianPlugin`].
pub struct SandRenderPlugin;

/// How the sand field is drawn; change it at run time.
#[derive(Resource, Clone, Debug, Reflect)]
#[reflect(Resource, Debug)]
pub struct SandRenderSettings {
    /// Spawn a terrain entity for the running field.
    pub terrain: bool,
    /// Most mesh segments per side (one per cell up to this; past it the mesh is coarser than
    /// the grid and the shader interpolates).
    pub max_mesh_segments: u32,
    /// Each chunk of the terrain mesh is drawn at the coarsest of its share of
    /// `max_mesh_segments`, halved per side, whose height error seen from the nearest active
    /// camera is at most this many pixels ([`lod`]); 0: always the finest.
    pub max_screen_error_px: f32,
    /// Multiplies heights for drawing (1 = true scale).
    pub vertical_scale: f32,
    /// What the terrain shows over the sand colour.
    pub overlay: SandOverlay,
    /// Overlay opacity in [0, 1].
    pub overlay_strength: f32,
    /// Range of the height ramp / debug view (m); `None`: the bed's current range.
    pub overlay_range_m: Option<Vec2>,
    /// Change (m) drawn at full colour in the erosion/deposition overlay.
    pub change_range_m: f32,
    /// Terrain colours and lighting (the rest of the uniform is set from the field).
    pub terrain_look: SandTerrainUniform,
    /// Draw airborne grains.
    pub particles: bool,
    /// Streak look: width, length, density, colour.
    pub particle_look: SandParticleUniform,
    /// Draw plant meshes.
    pub plant_visuals: bool,
    /// Read the bed back every this many frames for [`SandSurface`] (0: only at start).
    pub surface_readback_frames: u32,
    /// Light the sand with a clear sky that follows the brightest directional light (its
    /// elevation and illuminance, [`clear_sky_illuminance`]), overriding
    /// `terrain_look.sky_illuminance`. Off: `terrain_look.sky_illuminance` as set (zero = the
    /// scene's ambient light).
    pub sky_from_sun: bool,
    /// Recompute the relief's self-shadow and sky visibility ([`shade`]) every this many
    /// frames while the bed changes (and at once when the sun, the exaggeration or the field
    /// changes); 0: only then.
    pub shade_interval_frames: u32,
    /// Cells per side of a saltation-haze tile ([`haze`]): the grains in flight are counted
    /// per tile, so a tile should hold tens of them.
    pub haze_tile_cells: u32,
    /// Wall time over which the haze's per-frame grain counts are averaged (exponentially),
    /// s; 0: each frame's count alone.
    pub haze_smoothing_s: f32,
}

impl Default for SandRenderSettings {
    fn default() -> Self {
        Self {
            terrain: true,
            max_mesh_segments: 512,
            max_screen_error_px: 1.0,
            vertical_scale: 1.0,
            overlay: SandOverlay::None,
            overlay_strength: 0.8,
            overlay_range_m: None,
            change_range_m: 0.001,
            terrain_look: SandTerrainUniform::default(),
            particles: true,
            particle_look: SandParticleUniform::default(),
            plant_visuals: true,
            surface_readback_frames: 30,
            sky_from_sun: true,
            shade_interval_frames: 8,
            haze_tile_cells: 4,
            haze_smoothing_s: 0.2,
        }
    }
}

/// The CPU copy of a field's sand surface (field metres, bedrock + sand), on the field
/// entity: from the initial bed and then from periodic readbacks, a few frames behind the
/// GPU. Used for culling bounds, plant bases and picking on the displaced surface.
#[derive(Component, Clone, Debug, Default)]
pub struct SandSurface {
    /// The field generation it belongs to.
    pub generation: u32,
    /// Simulation step of the copy.
    pub step: u64,
    /// Grid columns.
    pub width: u32,
    /// Grid rows.
    pub height: u32,
    /// Cell size, field metres.
    pub cell_size_m: f32,
    /// Row-major, `width × height`.
    pub surface_m: Vec<f32>,
    /// Lowest surface, field metres.
    pub min_m: f32,
    /// Highest surface, field metres.
    pub max_m: f32,
}

impl SandSurface {
    fn from_quanta(generation: u32, step: u64, bed: &aeolian_model::SandBed, sand_q: &[i32], quantum_m: f64, cell_size_m: f64) -> Self {
        let surface_m: Vec<f32> = bed.bedrock_q.iter().zip(sand_q).map(|(&r, &s)| ((r as i64 + s as i64) as f64 * quantum_m) as f32).collect();
        let (min_m, max_m) = surface_m.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &z| (a.min(z), b.max(z)));
        Self { generation, step, width: bed.width, height: bed.height, cell_size_m: cell_size_m as f32, surface_m, min_m, max_m }
    }

    fn at(&self, i: i64, j: i64) -> f32 {
        let (w, h) = (self.width as i64, self.height as i64);
        self.surface_m[(j.rem_euclid(h) * w + i.rem_euclid(w)) as usize]
    }

    /// Surface height at field point (x, z) in field metres, bilinear between cell centres and
    /// periodic (the terrain shader's and `passes::surface_bilinear`'s rule). `None` before a
    /// field runs.
    pub fn height_at(&self, x: f32, z: f32) -> Option<f32> {
        if self.surface_m.is_empty() || !x.is_finite() || !z.is_finite() {
            return None;
        }
        let fx = x / self.cell_size_m - 0.5;
        let fy = z / self.cell_size_m - 0.5;
        let (ix, iy) = (fx.floor(), fy.floor());
        let (tx, ty) = (fx - ix, fy - iy);
        let (i, j) = (ix as i64, iy as i64);
        let a = self.at(i, j) + tx * (self.at(i + 1, j) - self.at(i, j));
        let b = self.at(i, j + 1) + tx * (self.at(i + 1, j + 1) - self.at(i, j + 1));
        Some(a + ty * (b - a))
    }

    /// Domain size in metres (x, z).
    pub fn size_m(&self) -> Vec2 {
        Vec2::new(self.width as f32 * self.cell_size_m, self.height as f32 * self.cell_size_m)
    }
}

/// The terrain entity spawned for a running field (a child of the field entity), with what
/// its mesh was built with (zero before the first build).
#[derive(Component, Clone, Debug)]
pub struct SandTerrain {
    /// The field entity it draws.
    pub field: Entity,
    /// The field generation it belongs to.
    pub generation: u32,
    /// Mesh segments per side of its finest part, as for the whole field (the chunk nearest a
    /// camera, [`lod`]).
    pub segments: UVec2,
    /// Quads of the mesh.
    pub quads: u32,
    /// The chunk levels of the built mesh.
    pub(crate) built: Vec<UVec2>,
}

/// The streak entity spawned for a running field (a child of it); `slots` is what its mesh
/// covers.
#[derive(Component, Clone, Copy, Debug)]
pub struct SandStreaks {
    /// The field entity whose grains it draws.
    pub field: Entity,
    /// The field generation it belongs to.
    pub generation: u32,
    /// Particle slots its mesh covers.
    pub slots: u32,
}

/// Terrain mesh segments for the field: one per cell up to `max_mesh_segments`.
fn terrain_segments(textures: &SandTextures, settings: &SandRenderSettings) -> UVec2 {
    UVec2::new(textures.width, textures.height).min(UVec2::splat(settings.max_mesh_segments.max(1)))
}

impl Plugin for SandRenderPlugin {
    fn build(&self, app: &mut App) {
        bevy::shader::load_shader_library!(app, "grain_light.wgsl");
        embedded_asset!(app, "terrain.wgsl");
        embedded_asset!(app, "particles.wgsl");
        app.add_plugins((MaterialPlugin::<SandMaterial>::default(), MaterialPlugin::<SandParticleMaterial>::default()))
            .init_resource::<SandRenderSettings>()
            .register_type::<SandRenderSettings>()
            .register_type::<PlantStyle>()
            .register_required_components::<SandField, SandSurface>()
            .register_required_components::<SandField, SandRoughness>()
            .add_systems(Startup, plants::init_plant_assets)
            .add_systems(Update, (shade::clear_due, spawn_field_entities, lod::update_terrain_lod, sync_meshes, update_roughness, update_surface, shade::update_shade, haze::update_haze, sync_materials, update_bounds, plants::sync_plant_visuals).chain().in_set(crate::plugin::SandSystems::Draw));
        if let Some(render_app) = app.get_sub_app_mut(bevy::render::RenderApp) {
            render_app
                .init_resource::<shade::ExtractedShades>()
                .init_resource::<shade::ShadePipeline>()
                .init_resource::<haze::ExtractedHazes>()
                .init_resource::<haze::HazePipeline>()
                .add_systems(bevy::render::ExtractSchedule, (shade::extract_shades, haze::extract_hazes))
                .add_systems(
                    bevy::render::renderer::RenderGraph,
                    (shade::run_shade_pass, haze::run_haze_pass).in_set(bevy::render::renderer::RenderGraphSystems::Render).after(crate::plugin::run_sand_passes).before(bevy::core_pipeline::schedule::camera_driver),
                );
        }
    }
}

/// The roughness image of a field's current vegetation bake (z0 per cell, R32Float), on the
/// field entity.
#[derive(Component, Clone, Debug, Default)]
pub struct SandRoughness {
    /// z0 per cell.
    pub image: Handle<Image>,
    /// The [`SandVegetation::field_generation`] the image holds (None: not built yet).
    built_for: Option<u32>,
}

/// Uploads z0 per cell when the main world's bake lands (the baked z0 the grains fly over,
/// else the bed's z0) or the field restarts — not for every plant change: the worker's copy
/// follows a drag a few frames later, and the image with it.
fn update_roughness(mut fields: Query<(&SandField, &SandVegetation, Ref<SandTextures>, &mut SandRoughness)>, mut images: ResMut<Assets<Image>>) {
    for (field, veg, textures, mut rough) in &mut fields {
        if !textures.is_changed() && rough.built_for == Some(veg.field_generation) {
            continue;
        }
        rough.built_for = Some(veg.field_generation);
        let p = &field.params;
        let n = p.cell_count();
        let z0_bed = p.roughness_length_m.unwrap_or(p.grain_diameter_m / 30.0) as f32;
        let values: Vec<f32> = match veg.field.as_ref() {
            Some(f) if f.cells.len() == n => f.cells.iter().map(|c| c[1]).collect(),
            _ => vec![z0_bed; n],
        };
        images.remove(&rough.image);
        let image = Image::new(
            Extent3d { width: p.width, height: p.height, depth_or_array_layers: 1 },
            TextureDimension::D2,
            bytemuck::cast_slice(&values).to_vec(),
            TextureFormat::R32Float,
            RenderAssetUsages::RENDER_WORLD,
        );
        rough.image = images.add(image);
    }
}

/// Despawns the entities of a field's previous run and spawns terrain and streaks for a new
/// one, as children of the field entity.
#[allow(clippy::too_many_arguments)]
fn spawn_field_entities(
    mut commands: Commands,
    mut fields: Query<(Entity, &mut SandTextures, &SandField)>,
    settings: Res<SandRenderSettings>,
    old_terrain: Query<(Entity, &SandTerrain)>,
    old_streaks: Query<(Entity, &SandStreaks)>,
    mut terrain_materials: ResMut<Assets<SandMaterial>>,
    mut particle_materials: ResMut<Assets<SandParticleMaterial>>,
) {
    let want_terrain = settings.terrain;
    // Entities of fields that are gone, or of an earlier run of a field.
    let current = |field: Entity| fields.get(field).ok().map(|(_, t, _)| t.generation);
    for (e, t) in &old_terrain {
        if current(t.field) != Some(t.generation) || !want_terrain {
            commands.entity(e).despawn();
        }
    }
    for (e, s) in &old_streaks {
        if current(s.field) != Some(s.generation) || !want_terrain {
            commands.entity(e).despawn();
        }
    }
    for (field, mut textures, sand) in &mut fields {
        // The pool copy feeds the streaks and the haze.
        let copy = settings.particles || haze::haze_wanted(&settings);
        if textures.copy_particles != copy {
            textures.copy_particles = copy;
        }
        let generation = textures.generation;
        if generation == 0 || !(textures.is_changed() || settings.is_changed()) {
            continue;
        }
        if !want_terrain || old_terrain.iter().any(|(_, t)| t.field == field && t.generation == generation) {
            continue;
        }
        let cells = UVec2::new(textures.width, textures.height);
        let size = cells.as_vec2() * textures.cell_size_m;
        let ext = SandTerrainExt::new(textures.field.clone(), cells, textures.cell_size_m);
        let material = terrain_materials.add(SandMaterial { base: sand_base_material(), extension: ext });
        commands.spawn((
            Name::new("sand terrain"),
            SandTerrain { field, generation, segments: UVec2::ZERO, quads: 0, built: Vec::new() },
            lod::SandTerrainLod::default(),
            ChildOf(field),
            // Built by `sync_meshes`.
            Mesh3d(Handle::default()),
            MeshMaterial3d(material),
            Transform::IDENTITY,
            NoAutoAabb,
            Aabb::from_min_max(Vec3::new(0.0, -1.0, 0.0), Vec3::new(size.x, 1.0, size.y)),
        ));
        let look = SandParticleUniform { cells, cell_size_m: textures.cell_size_m, ..settings.particle_look }.for_grains(sand.params.grain_diameter_m as f32);
        let material = particle_materials.add(SandParticleMaterial { params: look, particles: textures.particles.clone(), field: textures.field.clone() });
        commands.spawn((
            Name::new("sand streaks"),
            SandStreaks { field, generation, slots: 0 },
            ChildOf(field),
            Mesh3d(Handle::default()),
            MeshMaterial3d(material),
            Transform::IDENTITY,
            NoFrustumCulling,
            NotShadowCaster,
            if settings.particles { Visibility::Inherited } else { Visibility::Hidden },
        ));
    }
}

/// Keeps each field's [`SandSurface`] current: the initial bed when the field starts, then a
/// readback every `surface_readback_frames` frames — only while the bed can have changed
/// (steps ran or sand was sculpted since the last request), so a paused field costs no copies.
#[allow(clippy::type_complexity)]
fn update_surface(
    mut fields: Query<(Entity, &SandField, &SandTextures, Ref<SandHeights>, &SandStats, &mut SandReadbackRequest, &mut SandSurface)>,
    settings: Res<SandRenderSettings>,
    mut last: Local<HashMap<Entity, (u32, (u64, u64, u64))>>,
) {
    last.retain(|e, _| fields.contains(*e));
    for (entity, field, textures, heights, stats, mut request, mut surface) in &mut fields {
        let p = &field.params;
        let bed = &field.initial_bed;
        let quantum = p.advanced.sand_quantum_m;
        if textures.generation != surface.generation && textures.generation != 0 {
            *surface = SandSurface::from_quanta(textures.generation, 0, bed, &bed.sand_q, quantum, p.cell_size_m);
        }
        if heights.is_changed() && heights.generation == surface.generation && heights.sand_q.len() == bed.cell_count() {
            *surface = SandSurface::from_quanta(heights.generation, heights.step, bed, &heights.sand_q, quantum, p.cell_size_m);
        }
        let st = &stats.stats;
        let bed_state = (st.step, st.sculpt_added, st.sculpt_removed);
        let last = last.entry(entity).or_default();
        last.0 += 1;
        if settings.surface_readback_frames > 0 && last.0 >= settings.surface_readback_frames && bed_state != last.1 {
            last.0 = 0;
            last.1 = bed_state;
            request.heights = true;
        }
    }
}

/// Pushes settings and the field images into every material that follows them (a material
/// follows the field whose image it binds).
#[allow(clippy::type_complexity)]
fn sync_materials(
    settings: Res<SandRenderSettings>,
    fields: Query<(Entity, Ref<SandTextures>, Ref<SandRoughness>, Ref<SandSurface>, Option<Ref<shade::SandShade>>, Option<Ref<haze::SandHaze>>, &SandField)>,
    terrains: Query<Ref<SandTerrain>>,
    mut terrain_materials: ResMut<Assets<SandMaterial>>,
    mut particle_materials: ResMut<Assets<SandParticleMaterial>>,
    mut streaks: Query<&mut Visibility, With<SandStreaks>>,
    suns: Query<(Ref<DirectionalLight>, Ref<GlobalTransform>)>,
) {
    let mut any = false;
    let sun_changed = settings.sky_from_sun && suns.iter().any(|(l, t)| l.is_changed() || t.is_changed());
    let mut look = settings.terrain_look;
    if settings.sky_from_sun {
        let sun = brightest_sun(suns.iter().map(|(l, t)| (l.into_inner(), t.into_inner())));
        look.sky_illuminance = sun.map(|(lux, d)| clear_sky_illuminance(d.y.clamp(-1.0, 1.0).asin().to_degrees(), lux)).unwrap_or(Vec4::ZERO);
    }
    for (entity, textures, rough, surface, shade, haze, field) in &fields {
        // The mesh it is drawn with (its level of detail): coarser than the cells, the
        // fragments take their own normals.
        let built = terrains.iter().find(|t| t.field == entity && t.generation == textures.generation);
        let mesh_changed = built.as_ref().is_some_and(|t| t.is_changed());
        let per_cell = built.as_ref().is_some_and(|t| t.quads == textures.width * textures.height);
        let range_changed = surface.is_changed() && settings.overlay_range_m.is_none() && settings.overlay != SandOverlay::None;
        let pass_images_changed = shade.as_ref().is_some_and(|s| s.is_changed()) || haze.as_ref().is_some_and(|h| h.is_changed());
        if !(settings.is_changed() || sun_changed || pass_images_changed || mesh_changed || textures.is_changed() || rough.is_changed() || range_changed) || textures.generation == 0 {
            continue;
        }
        any = true;
        let cells = UVec2::new(textures.width, textures.height);
        let vs = settings.vertical_scale;
        let relief = (surface.max_m - surface.min_m).max(1.0e-4);
        let auto = Vec2::new(surface.min_m, surface.min_m + relief);
        let range = match settings.overlay {
            SandOverlay::ErosionDeposition => Vec2::new(0.0, settings.change_range_m),
            SandOverlay::DebugWorldHeight => settings.overlay_range_m.unwrap_or(auto * vs),
            SandOverlay::AirborneDepth => settings.overlay_range_m.unwrap_or(Vec2::new(0.0, 0.25)),
            _ => settings.overlay_range_m.unwrap_or(auto),
        };
        let ids: Vec<AssetId<SandMaterial>> = terrain_materials.iter().filter(|(_, m)| m.extension.follow_settings && m.extension.field == textures.field).map(|(id, _)| id).collect();
        for id in ids {
            if let Some(mut m) = terrain_materials.get_mut(id) {
                m.extension.params = SandTerrainUniform {
                    cells,
                    cell_size_m: textures.cell_size_m,
                    vertical_scale: vs,
                    overlay: settings.overlay.code(),
                    overlay_strength: settings.overlay_strength,
                    overlay_range: range,
                    fragment_normals: (!per_cell) as u32,
                    grain_diameter_m: field.params.grain_diameter_m as f32,
                    change_tau_s: crate::gpu::FIELD_CHANGE_TAU_S as f32,
                    haze_tiles: UVec2::ZERO,
                    haze_tile_cells: 1,
                    ..look
                };
                m.extension.roughness = rough.image.clone();
                if let Some(s) = shade.as_ref().filter(|s| s.generation == textures.generation) {
                    m.extension.shade = s.image.clone();
                    m.extension.slopes = s.slopes.clone();
                }
                if let Some(h) = haze.as_ref().filter(|h| h.generation == textures.generation) {
                    m.extension.haze = h.image.clone();
                    m.extension.params.haze_tiles = h.uniform.tiles;
                    m.extension.params.haze_tile_cells = h.uniform.tile_cells;
                }
            }
        }
        let ids: Vec<AssetId<SandParticleMaterial>> = particle_materials.iter().filter(|(_, m)| m.field == textures.field).map(|(id, _)| id).collect();
        for id in ids {
            if let Some(mut m) = particle_materials.get_mut(id) {
                m.params = SandParticleUniform { cells, cell_size_m: textures.cell_size_m, vertical_scale: vs, sky_illuminance: look.sky_illuminance, ..settings.particle_look }.for_grains(field.params.grain_diameter_m as f32);
            }
        }
    }
    if any || settings.is_changed() {
        for mut v in &mut streaks {
            *v = if settings.particles { Visibility::Inherited } else { Visibility::Hidden };
        }
    }
}

/// (Re)builds the terrain and streak meshes when what they need differs from what they were
/// built with: a new field, the level of detail ([`lod`]), or the streak density (vertex work is
/// proportional to the slots drawn, so the density control shrinks the mesh rather than
/// discarding slots in the shader).
fn sync_meshes(
    settings: Res<SandRenderSettings>,
    fields: Query<&SandTextures>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut terrain: Query<(&mut SandTerrain, &mut Mesh3d, &lod::SandTerrainLod), Without<SandStreaks>>,
    mut streaks: Query<(&mut SandStreaks, &mut Mesh3d), Without<SandTerrain>>,
) {
    for (mut t, mut m, lod) in &mut terrain {
        let Ok(textures) = fields.get(t.field) else { continue };
        if lod.chunks.is_empty() {
            continue;
        }
        let levels = lod.levels();
        if t.built != levels {
            let cells = UVec2::new(textures.width, textures.height);
            let chunks: Vec<(UVec4, UVec2)> = lod.chunks.iter().map(|c| (c.cells, c.level)).collect();
            let (mesh, quads) = terrain_mesh_chunked(textures.cell_size_m, cells, lod.grid, &chunks);
            meshes.remove(&m.0);
            m.0 = meshes.add(mesh);
            // The finest part, as segments over the whole field.
            let finest = lod.chunks.iter().map(|c| (c.level.as_vec2() * cells.as_vec2() / (c.cells.zw() - c.cells.xy()).as_vec2()).round().as_uvec2()).max_by_key(|s| s.x * s.y).unwrap_or(UVec2::ONE);
            t.segments = finest;
            t.quads = quads;
            t.built = levels;
        }
    }
    for (mut s, mut m) in &mut streaks {
        let Ok(textures) = fields.get(s.field) else { continue };
        let slots = particles::drawn_slots(textures.capacity, settings.particle_look.density);
        if s.slots != slots {
            meshes.remove(&m.0);
            m.0 = meshes.add(particles::streak_mesh(slots));
            s.slots = slots;
        }
    }
}

/// Culling bounds of each terrain: its bed's current range (scaled) with a margin of half
/// its relief plus 20 cells, so growth between readbacks stays inside.
fn update_bounds(fields: Query<Ref<SandSurface>>, settings: Res<SandRenderSettings>, mut terrain: Query<(&SandTerrain, &mut Aabb)>) {
    for (t, mut aabb) in &mut terrain {
        let Ok(surface) = fields.get(t.field) else { continue };
        if !(surface.is_changed() || settings.is_changed()) || surface.surface_m.is_empty() {
            continue;
        }
        let vs = settings.vertical_scale;
        let margin = 0.5 * (surface.max_m - surface.min_m) * vs + 20.0 * surface.cell_size_m;
        let size = surface.size_m();
        *aabb = Aabb::from_min_max(Vec3::new(0.0, surface.min_m * vs - margin, 0.0), Vec3::new(size.x, surface.max_m * vs + margin, size.y));
    }
}

/// The field frame and surface of `field`, for tools that convert world points.
pub fn field_surface<'a>(world: &'a World, field: Entity) -> Option<(FieldFrame, &'a SandSurface)> {
    let f = world.get::<SandField>(field)?;
    let at = world.get::<GlobalTransform>(field)?;
    Some((FieldFrame::new(f, at), world.get::<SandSurface>(field)?))
}

/// The brightest directional light: its illuminance and the world direction towards it (its
/// light travels along the transform's forward, −z). The sky and the shade pass follow it.
pub(crate) fn brightest_sun<'a>(suns: impl Iterator<Item = (&'a DirectionalLight, &'a GlobalTransform)>) -> Option<(f32, Vec3)> {
    suns.max_by(|a, b| a.0.illuminance.total_cmp(&b.0.illuminance)).map(|(l, t)| (l.illuminance, -t.forward().as_vec3()))
}

/// A sun for sand: a shadowing directional light at `elevation_deg` above the horizon,
/// shining from `azimuth_deg` (0 = from −x towards +x, 90 = from −z). Ripples a millimetre
/// high show only under grazing light, so scenes use 10–25°.
pub fn sun(elevation_deg: f32, azimuth_deg: f32, illuminance_lux: f32) -> (DirectionalLight, Transform) {
    let (el, az) = (elevation_deg.to_radians(), azimuth_deg.to_radians());
    let towards_sun = Vec3::new(-az.cos() * el.cos(), el.sin(), -az.sin() * el.cos());
    (
        // Grazing light on a nearly flat bed needs more bias than the defaults against acne.
        DirectionalLight { illuminance: illuminance_lux, shadow_maps_enabled: true, shadow_depth_bias: 0.08, shadow_normal_bias: 3.0, ..default() },
        Transform::from_translation(towards_sun).looking_at(Vec3::ZERO, Vec3::Y),
    )
}
