//! Plant visuals: a light mesh per plant entity (grass tussock, shrub, tree trunk, cactus),
//! a child of the [`Plant`] entity, scaled to its height and breadth and standing on the
//! sand surface under it (from [`super::SandSurface`], the CPU copy of its field's bed),
//! scaled with its field.

use super::{SandRenderSettings, SandSurface};
use crate::plugin::{plant_place, FieldFrame, Plant, SandField};
use aeolian_model::PlantKind;
use bevy::prelude::*;

/// How a plant is drawn. Without this component the style follows the plant: trunks are
/// [`PlantStyle::Trunk`], porous plants lower than their breadth tussocks, taller ones shrubs.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Reflect)]
#[reflect(Component, Debug, PartialEq)]
pub enum PlantStyle {
    /// A cone of grass.
    GrassTussock,
    /// A round shrub.
    Shrub,
    /// A tree trunk (cylinder).
    Trunk,
    /// A cactus (capsule).
    Cactus,
}

impl PlantStyle {
    /// Every style.
    pub const ALL: [PlantStyle; 4] = [PlantStyle::GrassTussock, PlantStyle::Shrub, PlantStyle::Trunk, PlantStyle::Cactus];

    /// The style a plant gets without a `PlantStyle` component.
    pub fn for_plant(p: &Plant) -> Self {
        match p.kind {
            PlantKind::Trunk => PlantStyle::Trunk,
            PlantKind::Porous if p.height_m < p.breadth_m => PlantStyle::GrassTussock,
            PlantKind::Porous => PlantStyle::Shrub,
        }
    }

    /// Name for the editor.
    pub fn name(self) -> &'static str {
        match self {
            PlantStyle::GrassTussock => "grass tussock",
            PlantStyle::Shrub => "shrub",
            PlantStyle::Trunk => "tree trunk",
            PlantStyle::Cactus => "cactus",
        }
    }
}

/// Marks the visual child of a plant.
#[derive(Component, Clone, Copy, Debug)]
pub struct PlantVisual {
    /// The style drawn.
    pub style: PlantStyle,
}

/// Unit meshes and materials of the styles, made once.
#[derive(Resource)]
pub(crate) struct PlantAssets {
    meshes: [Handle<Mesh>; 4],
    materials: [Handle<StandardMaterial>; 4],
}

pub(crate) fn init_plant_assets(mut commands: Commands, mut meshes: ResMut<Assets<Mesh>>, mut materials: ResMut<Assets<StandardMaterial>>) {
    // Unit shapes: base at y = 0, height 1, breadth (diameter) 1.
    let tussock = meshes.add(Cone { radius: 0.5, height: 1.0 }.mesh().resolution(10).build().translated_by(Vec3::Y * 0.5));
    let shrub = meshes.add(Sphere::new(0.5).mesh().ico(2).unwrap_or_else(|_| Sphere::new(0.5).mesh().build()).translated_by(Vec3::Y * 0.5));
    let trunk = meshes.add(Cylinder::new(0.5, 1.0).mesh().resolution(16).build().translated_by(Vec3::Y * 0.5));
    let cactus = meshes.add(Capsule3d::new(0.5, 1.0).mesh().build().scaled_by(Vec3::new(1.0, 0.5, 1.0)).translated_by(Vec3::Y * 0.5));
    let mat = |m: &mut Assets<StandardMaterial>, c: Color, rough: f32| m.add(StandardMaterial { base_color: c, perceptual_roughness: rough, ..default() });
    let materials = [
        mat(&mut materials, Color::srgb(0.55, 0.58, 0.22), 0.9),
        mat(&mut materials, Color::srgb(0.36, 0.45, 0.20), 0.9),
        mat(&mut materials, Color::srgb(0.40, 0.28, 0.18), 0.8),
        mat(&mut materials, Color::srgb(0.25, 0.50, 0.28), 0.6),
    ];
    commands.insert_resource(PlantAssets { meshes: [tussock, shrub, trunk, cactus], materials });
}

fn style_index(s: PlantStyle) -> usize {
    PlantStyle::ALL.iter().position(|x| *x == s).unwrap_or(0)
}

/// The visual's transform under a plant standing at field-local `at` on `surface`, relative
/// to the plant entity at `plant_at`: on the surface, sized in field metres.
fn visual_transform(p: &Plant, at: Vec3, frame: &FieldFrame, plant_at: &GlobalTransform, surface: &SandSurface, vertical_scale: f32) -> Transform {
    let ground = surface.height_at(at.x, at.z).unwrap_or(0.0) * vertical_scale;
    let (h, b) = (p.height_m.max(0.0) as f32, p.breadth_m.max(0.0) as f32);
    let in_field = Transform::from_xyz(at.x, ground, at.z).with_scale(Vec3::new(b.max(1e-4), h.max(1e-4), b.max(1e-4)));
    GlobalTransform::from(frame.world_from_field * in_field.compute_affine()).reparented_to(plant_at)
}

/// Adds, restyles, rescales and re-grounds plant visuals; hides them when switched off.
#[allow(clippy::type_complexity)]
pub(crate) fn sync_plant_visuals(
    mut commands: Commands,
    assets: Option<Res<PlantAssets>>,
    settings: Res<SandRenderSettings>,
    fields: Query<(Entity, &SandField, &GlobalTransform, Ref<SandSurface>)>,
    plants: Query<(Entity, &Plant, &Transform, &GlobalTransform, Option<&ChildOf>, Option<&PlantStyle>, Option<&Children>)>,
    changed: Query<(), Or<(Changed<Plant>, Changed<PlantStyle>, Changed<GlobalTransform>)>>,
    mut visuals: Query<(&PlantVisual, &mut Transform, &mut Visibility), Without<Plant>>,
) {
    let Some(assets) = assets else { return };
    let mut frames: Vec<(Entity, FieldFrame)> = fields.iter().map(|(e, f, at, _)| (e, FieldFrame::new(f, at))).collect();
    frames.sort_by_key(|(e, _)| *e);
    let refresh_all = settings.is_changed() || fields.iter().any(|f| f.3.is_changed());
    for (entity, plant, local, at, parent, style, children) in &plants {
        if !refresh_all && !changed.contains(entity) && children.is_some_and(|c| c.iter().any(|c| visuals.contains(c))) {
            continue;
        }
        let Some((field, place)) = plant_place(&frames, local, at, parent) else { continue };
        let (Some((_, frame)), Ok((_, _, _, surface))) = (frames.iter().find(|(e, _)| *e == field), fields.get(field)) else { continue };
        let style = style.copied().unwrap_or_else(|| PlantStyle::for_plant(plant));
        let tf = visual_transform(plant, place, frame, at, &surface, settings.vertical_scale);
        let vis = if settings.plant_visuals { Visibility::Inherited } else { Visibility::Hidden };
        let mut found = false;
        for child in children.into_iter().flat_map(|c| c.iter()) {
            if let Ok((v, mut t, mut visibility)) = visuals.get_mut(child) {
                if v.style != style {
                    commands.entity(child).despawn();
                    continue;
                }
                found = true;
                *t = tf;
                *visibility = vis;
            }
        }
        if !found {
            let i = style_index(style);
            commands.entity(entity).with_child((PlantVisual { style }, Mesh3d(assets.meshes[i].clone()), MeshMaterial3d(assets.materials[i].clone()), tf, vis));
        }
    }
}
