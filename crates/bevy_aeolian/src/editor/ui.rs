//! The in-game editor (bevy_egui): F2 opens it. Windows for plants, wind and sand, sculpting,
//! views, live numbers and files; mouse tools on the terrain. The windows only queue
//! [`UiAction`]s; one exclusive system applies them through the editor core (`super`), the
//! same functions tests call. Clicks over an editor window never reach the terrain.

use super::*;
use crate::plugin::{SandClock, SandStatus, SandVegetation};
use crate::render::SandOverlay;
use aeolian_model::sculpt::BrushMode;
use aeolian_model::vegetation::{WAKE_BETA, WAKE_LENGTH_HEIGHTS};
use bevy::render::view::screenshot::{save_to_disk, Screenshot};
use bevy_egui::{egui, EguiContexts, EguiPlugin, EguiPrimaryContextPass};
use std::collections::VecDeque;

/// The egui editor. Needs [`crate::plugin::AeolianPlugin`] and [`crate::render::SandRenderPlugin`];
/// adds bevy_egui's plugin if the app has none.
pub struct SandEditorPlugin;

impl Plugin for SandEditorPlugin {
    fn build(&self, app: &mut App) {
        if !app.is_plugin_added::<EguiPlugin>() {
            app.add_plugins(EguiPlugin::default());
        }
        app.add_plugins(SandEditorCorePlugin)
            .init_resource::<EditorUi>()
            .add_systems(Update, (toggle_editor, sample_numbers, pointer_tools, apply_actions).chain())
            .add_systems(EguiPrimaryContextPass, (editor_windows, scene_overlay));
    }
}

/// Mouse tools.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tool {
    /// Click: select a plant or place the palette's plant; drag: move; right-click: delete.
    Plant,
    /// Click: plant a patch (density, radius).
    Scatter,
    /// Add sand under the brush.
    Raise,
    /// Remove sand under the brush (never below the bedrock).
    Lower,
    /// Move sand from higher to lower neighbours.
    Smooth,
}

/// What the windows and mouse ask for; applied in order by `apply_actions`.
#[derive(Clone, Debug)]
pub enum UiAction {
    /// Place the palette's plant at field point (x, z).
    Place {
        /// Field x, m.
        x: f32,
        /// Field y, m.
        z: f32,
    },
    /// Scatter the palette's plant around field point (x, z).
    Scatter {
        /// Field x, m.
        x: f32,
        /// Field y, m.
        z: f32,
    },
    /// Select a plant (or none).
    Select(Option<PlantId>),
    /// Move the dragged plant to field point (x, z).
    DragTo {
        /// Field x, m.
        x: f32,
        /// Field y, m.
        z: f32,
    },
    /// The mouse button came up: record a drag or a stroke.
    EndDrag,
    /// Delete a plant.
    Delete(PlantId),
    /// Change a plant.
    SetSpec(PlantId, PlantSpec),
    /// One brush application.
    Sculpt(Brush),
    /// Undo the last edit.
    Undo,
    /// Redo the last undone edit.
    Redo,
    /// Change the running field's settings live.
    Tune(SandParams),
    /// Restart the field from its initial bed.
    Reset,
    /// Restart from the scene's initial bed with new settings (for those that size buffers).
    ResetWith(SandParams),
    /// Save the scene and its bed.
    Save,
    /// Load the scene file.
    Load,
    /// Write the heights as a 16-bit PNG.
    ExportHeights,
    /// Save a screenshot of the window.
    Screenshot,
}

/// Editor state.
#[derive(Resource)]
pub struct EditorUi {
    /// The editor is shown (F2).
    pub open: bool,
    /// Opens (true) or shuts (false) every section of the panel on the next frame.
    pub expand_all: Option<bool>,
    /// The mouse tool.
    pub tool: Tool,
    /// The plant palette.
    pub presets: Vec<PlantPreset>,
    /// Index of the palette entry placed.
    pub preset: usize,
    /// Plants per m² the scatter brush asks for.
    pub scatter_density_per_m2: f32,
    /// Radius of the scatter brush, field metres.
    pub scatter_radius_m: f32,
    /// Radius of the sculpt brush, field metres.
    pub brush_radius_m: f32,
    /// Raise/lower depth at the brush centre per frame, m; smooth strength in [0, 1].
    pub brush_amount_m: f32,
    /// Strength of the smooth brush in [0, 1].
    pub smooth_strength: f32,
    /// The selected plant.
    pub selected: Option<PlantId>,
    drag: Option<(PlantId, PlantSpec)>,
    /// Settings being edited (applied live when valid).
    pub draft: Option<SandParams>,
    /// The last action's outcome, shown in the panel.
    pub message: Option<Result<String, String>>,
    /// Where scenes are saved and loaded.
    pub scene_path: String,
    /// Where the heights PNG goes.
    pub heights_path: String,
    /// Where screenshots go.
    pub screenshot_path: String,
    /// Actions queued by the panel and the mouse, applied in order.
    pub actions: Vec<UiAction>,
    flux: VecDeque<f32>,
    last_flux: Option<(u64, u64, u64)>,
    stats_at: VecDeque<(u64, u64, u64, u64)>,
    /// bed + airborne − expected sand at the last matching readback (0 when exact).
    pub sand_drift: Option<i64>,
    stroke_requested: i64,
    scatter_seed: u32,
}

impl Default for EditorUi {
    fn default() -> Self {
        Self {
            open: false,
            expand_all: None,
            tool: Tool::Plant,
            presets: PlantPreset::palette(),
            preset: 0,
            scatter_density_per_m2: 8.0,
            scatter_radius_m: 0.25,
            brush_radius_m: 0.08,
            brush_amount_m: 0.0005,
            smooth_strength: 0.5,
            selected: None,
            drag: None,
            draft: None,
            message: None,
            scene_path: "out/editor/scene.ron".into(),
            heights_path: "out/editor/heights.png".into(),
            screenshot_path: "out/editor/screenshot.png".into(),
            actions: Vec::new(),
            flux: VecDeque::new(),
            last_flux: None,
            stats_at: VecDeque::new(),
            sand_drift: None,
            stroke_requested: 0,
            scatter_seed: 1,
        }
    }
}

fn toggle_editor(keys: Res<ButtonInput<KeyCode>>, mut ui: ResMut<EditorUi>, wants: Option<Res<bevy_egui::input::EguiWantsInput>>) {
    if wants.is_some_and(|w| w.wants_any_keyboard_input()) {
        return;
    }
    if keys.just_pressed(KeyCode::F2) {
        ui.open = !ui.open;
    }
    if !ui.open {
        return;
    }
    let ctrl = keys.pressed(KeyCode::ControlLeft) || keys.pressed(KeyCode::ControlRight);
    if ctrl && keys.just_pressed(KeyCode::KeyZ) {
        ui.actions.push(UiAction::Undo);
    }
    if ctrl && keys.just_pressed(KeyCode::KeyY) {
        ui.actions.push(UiAction::Redo);
    }
    if keys.just_pressed(KeyCode::Delete) {
        if let Some(id) = ui.selected {
            ui.actions.push(UiAction::Delete(id));
        }
    }
}

/// Flux history (for the plot) and the sand balance: bed (readback) + airborne − expected,
/// from stats and heights taken at the same step.
fn sample_numbers(fields: Query<(Entity, Has<SandEditorTarget>, Ref<SandStats>, Ref<SandHeights>, &SandField)>, mut ui: ResMut<EditorUi>) {
    let Some((_, _, stats, heights, field)) = fields.iter().min_by_key(|f| (!f.1, f.0)) else { return };
    let s = &stats.stats;
    if stats.is_changed() {
        let c = s.counters;
        if let Some((step0, pos0, neg0)) = ui.last_flux {
            if s.step > step0 {
                let secs = (s.step - step0) as f64 * field.params.dt_s;
                let q = aeolian_model::scene::mean_flux(&field.params, c.flux_pos_um.saturating_sub(pos0), c.flux_neg_um.saturating_sub(neg0), secs);
                ui.flux.push_back(q as f32);
                if ui.flux.len() > 240 {
                    ui.flux.pop_front();
                }
            }
        }
        ui.last_flux = Some((s.step, c.flux_pos_um, c.flux_neg_um));
        // Quanta in the air (M per grain under morphological acceleration).
        let airborne_q = c.airborne() * field.params.advanced.morphological_acceleration as u64;
        ui.stats_at.push_back((s.step, airborne_q, s.sculpt_added, s.sculpt_removed));
        if ui.stats_at.len() > 120 {
            ui.stats_at.pop_front();
        }
    }
    if heights.is_changed() && heights.generation == stats.generation {
        if let Some(&(_, airborne, added, removed)) = ui.stats_at.iter().find(|e| e.0 == heights.step) {
            let bed: i64 = heights.sand_q.iter().map(|&v| v as i64).sum();
            ui.sand_drift = Some(bed + airborne as i64 - (stats.initial_sand as i64 + added as i64 - removed as i64));
        }
    }
}

/// The camera drawing to the primary window, and the cursor's ray.
fn cursor_ray(world: &mut World) -> Option<Ray3d> {
    let cursor = world.query::<&Window>().iter(world).find_map(|w| w.cursor_position())?;
    let mut q = world.query::<(&Camera, &GlobalTransform)>();
    let (cam, gt) = q.iter(world).filter(|(c, _)| c.is_active).max_by_key(|(c, _)| c.order)?;
    cam.viewport_to_world(gt, cursor).ok()
}

/// Mouse tools on the terrain (not under an editor window).
fn pointer_tools(world: &mut World) {
    if !world.resource::<EditorUi>().open {
        return;
    }
    if world.get_resource::<bevy_egui::input::EguiWantsInput>().is_some_and(|w| w.wants_any_pointer_input()) {
        return;
    }
    let buttons = world.resource::<ButtonInput<MouseButton>>().clone();
    let Some(ray) = cursor_ray(world) else { return };
    let Some(hit) = pick_field(world, ray) else {
        if buttons.just_released(MouseButton::Left) {
            world.resource_mut::<EditorUi>().actions.push(UiAction::EndDrag);
        }
        return;
    };
    let tool = world.resource::<EditorUi>().tool;
    let Some(cell) = edited_field(world).and_then(|f| world.get::<SandSurface>(f)).map(|s| s.cell_size_m) else { return };
    let mut acts = Vec::new();
    match tool {
        Tool::Plant => {
            if buttons.just_pressed(MouseButton::Left) {
                match plant_near(world, hit.x, hit.z, 2.0 * cell) {
                    Some((_, id)) => acts.push(UiAction::Select(Some(id))),
                    None => acts.push(UiAction::Place { x: hit.x, z: hit.z }),
                }
            } else if buttons.pressed(MouseButton::Left) {
                acts.push(UiAction::DragTo { x: hit.x, z: hit.z });
            }
            if buttons.just_released(MouseButton::Left) {
                acts.push(UiAction::EndDrag);
            }
            if buttons.just_pressed(MouseButton::Right) {
                if let Some((_, id)) = plant_near(world, hit.x, hit.z, 2.0 * cell) {
                    acts.push(UiAction::Delete(id));
                }
            }
        }
        Tool::Scatter => {
            if buttons.just_pressed(MouseButton::Left) {
                acts.push(UiAction::Scatter { x: hit.x, z: hit.z });
            }
        }
        Tool::Raise | Tool::Lower | Tool::Smooth => {
            let ui = world.resource::<EditorUi>();
            if buttons.pressed(MouseButton::Left) {
                let (mode, amount) = match tool {
                    Tool::Raise => (BrushMode::Raise, ui.brush_amount_m as f64),
                    Tool::Lower => (BrushMode::Lower, ui.brush_amount_m as f64),
                    _ => (BrushMode::Smooth, ui.smooth_strength as f64),
                };
                acts.push(UiAction::Sculpt(Brush { mode, center_m: (hit.x as f64, hit.z as f64), radius_m: ui.brush_radius_m as f64, amount_m: amount }));
            }
            if buttons.just_released(MouseButton::Left) {
                acts.push(UiAction::EndDrag);
            }
        }
    }
    world.resource_mut::<EditorUi>().actions.extend(acts);
}

fn say(world: &mut World, r: Result<String, String>) {
    world.resource_mut::<EditorUi>().message = Some(r);
}

/// Applies queued actions through the editor core.
fn apply_actions(world: &mut World) {
    let actions = std::mem::take(&mut world.resource_mut::<EditorUi>().actions);
    for a in actions {
        match a {
            UiAction::Place { x, z } => {
                let ui = world.resource::<EditorUi>();
                let preset = ui.presets[ui.preset.min(ui.presets.len() - 1)].clone();
                match place_plant(world, &preset, x, z) {
                    Ok(id) => {
                        let mut ui = world.resource_mut::<EditorUi>();
                        ui.selected = Some(id);
                        ui.drag = None;
                    }
                    Err(e) => say(world, Err(e)),
                }
            }
            UiAction::Scatter { x, z } => {
                let ui = world.resource::<EditorUi>();
                let preset = ui.presets[ui.preset.min(ui.presets.len() - 1)].clone();
                let (r, density) = (ui.scatter_radius_m.max(0.0), ui.scatter_density_per_m2.max(0.0));
                let seed = ui.scatter_seed;
                let placed = match scatter_plants(world, &preset, x, z, r, density, seed as u64) {
                    Ok(n) => n,
                    Err(e) => {
                        say(world, Err(e));
                        continue;
                    }
                };
                world.resource_mut::<EditorUi>().scatter_seed += 1;
                say(world, Ok(format!("scattered {placed} plants (undo removes them one by one)")));
            }
            UiAction::Select(id) => {
                let start = id.and_then(|i| find_plant(world, i)).and_then(|e| plant_spec(world, e));
                let mut ui = world.resource_mut::<EditorUi>();
                ui.selected = id;
                ui.drag = id.zip(start);
            }
            UiAction::DragTo { x, z } => {
                let Some((id, _)) = world.resource::<EditorUi>().drag.clone() else { continue };
                if let Some(e) = find_plant(world, id) {
                    let y = ground_y(world, x, z);
                    if let Some(mut t) = world.entity_mut(e).get_mut::<Transform>() {
                        t.translation = Vec3::new(x, y, z);
                    }
                }
            }
            UiAction::EndDrag => {
                let drag = world.resource_mut::<EditorUi>().drag.take();
                if let Some((id, start)) = drag {
                    if let Some(now) = find_plant(world, id).and_then(|e| plant_spec(world, e)) {
                        if now.position_m != start.position_m {
                            if let Err(e) = record_applied(world, Edit::Set { id, spec: start }) {
                                say(world, Err(e));
                            }
                        }
                    }
                }
                let n = std::mem::take(&mut world.resource_mut::<EditorUi>().stroke_requested);
                if n != 0 {
                    say(world, Ok(format!("stroke: {n:+} quanta requested (sculpt counters show what was applied)")));
                }
            }
            UiAction::Delete(id) => {
                if let Err(e) = edit(world, Edit::Despawn { id }) {
                    say(world, Err(e));
                }
                let mut ui = world.resource_mut::<EditorUi>();
                if ui.selected == Some(id) {
                    ui.selected = None;
                }
            }
            UiAction::SetSpec(id, spec) => {
                if let Err(e) = edit(world, Edit::Set { id, spec }) {
                    say(world, Err(e));
                }
            }
            UiAction::Sculpt(brush) => match sculpt(world, &brush) {
                Ok(n) => world.resource_mut::<EditorUi>().stroke_requested += n,
                Err(e) => say(world, Err(e)),
            },
            UiAction::Undo => {
                let ok = undo(world);
                say(world, if ok { Ok("undone".into()) } else { Err("nothing to undo".into()) });
            }
            UiAction::Redo => {
                let ok = redo(world);
                say(world, if ok { Ok("redone".into()) } else { Err("nothing to redo".into()) });
            }
            UiAction::Tune(p) => {
                if let Err(e) = tune(world, p) {
                    say(world, Err(e));
                }
            }
            UiAction::Reset => {
                let Some(e) = edited_field(world) else { continue };
                let Some(field) = world.get::<SandField>(e).cloned() else { continue };
                world.entity_mut(e).insert(field);
                say(world, Ok("reset to the scene's initial bed (current settings)".into()));
            }
            UiAction::ResetWith(p) => {
                let Some(e) = edited_field(world) else { continue };
                let Some(mut field) = world.get::<SandField>(e).cloned() else { continue };
                field.params = p;
                world.entity_mut(e).insert(field);
                world.resource_mut::<EditorUi>().draft = None;
                say(world, Ok("reset with the new settings".into()));
            }
            UiAction::Save => {
                let path = PathBuf::from(&world.resource::<EditorUi>().scene_path);
                if let Err(e) = request_save(world, &path) {
                    say(world, Err(e));
                }
            }
            UiAction::Load => {
                let path = PathBuf::from(&world.resource::<EditorUi>().scene_path);
                let r = load_scene(world, &path).map(|_| format!("loaded {}", path.display()));
                world.resource_mut::<EditorUi>().draft = None;
                say(world, r);
            }
            UiAction::ExportHeights => {
                let path = PathBuf::from(&world.resource::<EditorUi>().heights_path);
                let r = export_heights(world, &path).map(|(lo, hi)| format!("wrote {} ({:.4}–{:.4} m)", path.display(), lo, hi));
                say(world, r);
            }
            UiAction::Screenshot => {
                let path = PathBuf::from(&world.resource::<EditorUi>().screenshot_path);
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    if let Err(e) = std::fs::create_dir_all(dir) {
                        say(world, Err(format!("cannot create {}: {e}", dir.display())));
                        continue;
                    }
                }
                world.spawn(Screenshot::primary_window()).observe(save_to_disk(path.clone()));
                say(world, Ok(format!("screenshot → {}", path.display())));
            }
        }
    }
    let saved = world.resource_mut::<EditorFiles>().last.take();
    if let Some(r) = saved {
        say(world, r);
    }
    let retuned = edited_field(world).and_then(|e| world.get_mut::<SandRetune>(e)?.result.take());
    if let Some(r) = retuned {
        match r {
            Ok(()) => {}
            Err(e) => say(world, Err(format!("refused: {e}"))),
        }
    }
}

fn num(ui: &mut egui::Ui, label: &str, v: &mut f64, speed: f64, range: std::ops::RangeInclusive<f64>) -> bool {
    ui.horizontal(|ui| {
        ui.label(label);
        ui.add(egui::DragValue::new(v).speed(speed).range(range).max_decimals(6)).changed()
    })
    .inner
}

#[allow(clippy::too_many_arguments)]
fn editor_windows(
    mut contexts: EguiContexts,
    mut ui_state: ResMut<EditorUi>,
    fields: Query<(Entity, Has<SandEditorTarget>, &SandField, &SandStats, &SandStatus)>,
    mut clock: ResMut<SandClock>,
    mut settings: ResMut<SandRenderSettings>,
    time: Res<Time>,
    plants: Query<(&PlantId, &Plant, &Transform)>,
    files: Res<EditorFiles>,
) -> Result {
    if !ui_state.open {
        return Ok(());
    }
    let edited = fields.iter().min_by_key(|f| (!f.1, f.0));
    let default_stats = SandStats::default();
    let selected = ui_state.selected.and_then(|id| plants.iter().find(|(i, _, _)| **i == id)).map(|(_, pl, tf)| pl.spec(tf.translation));
    let view = EditorView {
        field: edited.map(|f| f.2),
        stats: edited.map_or(&default_stats, |f| f.3),
        status: edited.map_or(SandStatus::Idle, |f| f.4.clone()),
        clock: &mut clock,
        settings: &mut settings,
        frame_s: time.delta_secs_f64(),
        selected,
        saving: files.saving(),
    };
    let ctx = contexts.ctx_mut()?;
    editor_panel(ctx, &mut ui_state, view);
    Ok(())
}

/// What the editor panel shows and edits besides its own state.
pub struct EditorView<'a> {
    /// The edited field.
    pub field: Option<&'a SandField>,
    /// Its stats.
    pub stats: &'a SandStats,
    /// Its status.
    pub status: SandStatus,
    /// The sand clock.
    pub clock: &'a mut SandClock,
    /// The drawing settings.
    pub settings: &'a mut SandRenderSettings,
    /// Last frame's duration, s.
    pub frame_s: f64,
    /// The selected plant's spec.
    pub selected: Option<PlantSpec>,
    /// A save is waiting for its readback.
    pub saving: bool,
}

/// Widest the editor panel gets, as a fraction of the screen: the scene keeps the rest.
pub const PANEL_MAX_FRACTION: f32 = 0.3;

/// The editor: one resizable panel on the left (at most [`PANEL_MAX_FRACTION`] of the
/// screen, scrolling when its sections do not fit), its sections collapsible — nothing
/// floats over the scene or over another section. Returns the panel's rectangle.
pub fn editor_panel(ctx: &egui::Context, st: &mut EditorUi, v: EditorView<'_>) -> egui::Rect {
    let screen = ctx.viewport_rect();
    let width = (screen.width() * PANEL_MAX_FRACTION).min(340.0);
    let mut root = egui::Ui::new(ctx.clone(), "aeolian editor root".into(), egui::UiBuilder::new().layer_id(egui::LayerId::background()).max_rect(screen));
    egui::Panel::left("aeolian editor")
        .resizable(true)
        .default_size(width)
        .size_range(width.min(260.0)..=width)
        .show(&mut root, |ui| {
            let force = st.expand_all.take();
            ui.horizontal(|ui| {
                if ui.small_button("expand all").clicked() {
                    st.expand_all = Some(true);
                }
                if ui.small_button("collapse all").clicked() {
                    st.expand_all = Some(false);
                }
            });
            egui::ScrollArea::vertical().show(ui, |ui| {
                egui::CollapsingHeader::new("Plants & tools").default_open(true).open(force).show(ui, |ui| {
                    ui.horizontal(|ui| {
                        for (t, name) in [(Tool::Plant, "plant"), (Tool::Scatter, "scatter"), (Tool::Raise, "raise"), (Tool::Lower, "lower"), (Tool::Smooth, "smooth")] {
                            ui.selectable_value(&mut st.tool, t, name);
                        }
                    });
                    ui.horizontal(|ui| {
                        for i in 0..st.presets.len() {
                            let name = st.presets[i].style.name();
                            ui.selectable_value(&mut st.preset, i, name);
                        }
                    });
                    let i = st.preset.min(st.presets.len() - 1);
                    let p = &mut st.presets[i];
                    num(ui, "height m", &mut p.height_m, 0.005, 0.0..=5.0);
                    num(ui, "breadth m", &mut p.breadth_m, 0.005, 0.0..=5.0);
                    num(ui, "porosity", &mut p.porosity, 0.01, 0.0..=1.0);
                    let mut cd = p.drag_coefficient.unwrap_or(aeolian_model::vegetation::guan_drag_coefficient(p.porosity));
                    let mut own = p.drag_coefficient.is_some();
                    ui.horizontal(|ui| {
                        ui.checkbox(&mut own, "own C_d");
                        if own {
                            ui.add(egui::DragValue::new(&mut cd).speed(0.01).range(0.0..=5.0));
                        } else {
                            ui.label(format!("Guan: {cd:.2}"));
                        }
                    });
                    p.drag_coefficient = own.then_some(cd);
                    if st.tool == Tool::Scatter {
                        ui.add(egui::Slider::new(&mut st.scatter_density_per_m2, 0.0..=100.0).text("plants/m²"));
                        ui.add(egui::Slider::new(&mut st.scatter_radius_m, 0.01..=2.0).text("radius m"));
                    }
                    if matches!(st.tool, Tool::Raise | Tool::Lower | Tool::Smooth) {
                        ui.add(egui::Slider::new(&mut st.brush_radius_m, 0.01..=1.0).text("brush radius m"));
                        if st.tool == Tool::Smooth {
                            ui.add(egui::Slider::new(&mut st.smooth_strength, 0.0..=1.0).text("strength"));
                        } else {
                            ui.add(egui::Slider::new(&mut st.brush_amount_m, 0.00001..=0.01).logarithmic(true).text("depth m / frame"));
                        }
                    }
                    ui.separator();
                    if let Some(id) = st.selected {
                        if let Some(mut spec) = v.selected.clone() {
                            ui.label(format!("selected plant {} at ({:.3}, {:.3}) m", id.0, spec.position_m.0, spec.position_m.1));
                            let before = spec.clone();
                            num(ui, "height m", &mut spec.height_m, 0.005, 0.0..=5.0);
                            num(ui, "breadth m", &mut spec.breadth_m, 0.005, 0.0..=5.0);
                            num(ui, "porosity", &mut spec.porosity, 0.01, 0.0..=1.0);
                            if spec != before {
                                st.actions.push(UiAction::SetSpec(id, spec));
                            }
                            if ui.button("delete (Del / right-click)").clicked() {
                                st.actions.push(UiAction::Delete(id));
                            }
                        }
                    } else {
                        ui.label("click the sand to place, a plant to select; drag to move");
                    }
                    ui.horizontal(|ui| {
                        if ui.button("undo (Ctrl+Z)").clicked() {
                            st.actions.push(UiAction::Undo);
                        }
                        if ui.button("redo (Ctrl+Y)").clicked() {
                            st.actions.push(UiAction::Redo);
                        }
                    });
                });
                egui::CollapsingHeader::new("Wind & sand").default_open(false).open(force).show(ui, |ui| {
                    if let Some(field) = v.field {
                        let mut d = st.draft.clone().unwrap_or_else(|| field.params.clone());
                        let mut changed = false;
                        changed |= num(ui, "u* m/s", &mut d.friction_velocity_m_s, 0.005, 0.0..=10.0);
                        changed |= num(ui, "wind direction °", &mut d.wind_direction_deg, 1.0, -360.0..=720.0);
                        changed |= num(ui, "grain diameter m", &mut d.grain_diameter_m, 0.00001, 0.0..=0.01);
                        let mut z0 = d.roughness_length_m.unwrap_or(d.grain_diameter_m / 30.0);
                        if num(ui, "roughness z0 m", &mut z0, 0.000001, 0.0..=10.0) {
                            d.roughness_length_m = Some(z0);
                            changed = true;
                        }
                        changed |= num(ui, "repose angle °", &mut d.repose_angle_deg, 0.1, 0.0..=89.0);
                        let mut budget = d.max_particles as f64;
                        if num(ui, "particle budget (on reset)", &mut budget, 256.0, 0.0..=4_194_304.0) {
                            d.max_particles = budget as u32;
                        }
                        match d.validate() {
                            Err(e) => {
                                ui.colored_label(egui::Color32::LIGHT_RED, format!("refused: {e}"));
                            }
                            Ok(()) if changed => {
                                if crate::plugin::restart_needed(&field.params, &d).is_none() {
                                    st.actions.push(UiAction::Tune(d.clone()));
                                }
                            }
                            Ok(()) => {}
                        }
                        if let Some(e) = crate::plugin::restart_needed(&field.params, &d) {
                            ui.colored_label(egui::Color32::YELLOW, format!("{}: {}", e.field, e.message));
                            if ui.button("reset with these settings").clicked() {
                                st.actions.push(UiAction::ResetWith(d.clone()));
                            }
                        }
                        st.draft = Some(d);
                    }
                    let clock = &mut *v.clock;
                    ui.horizontal(|ui| {
                        match &mut clock.pacing {
                            crate::plugin::SandPacing::RealTime { max_steps_per_frame } => {
                                ui.label("max steps/frame");
                                ui.add(egui::DragValue::new(max_steps_per_frame).range(0..=1000));
                            }
                            crate::plugin::SandPacing::StepsPerFrame => {
                                ui.label("steps/frame");
                                ui.add(egui::DragValue::new(&mut clock.substeps_per_frame).range(0..=1000));
                            }
                        }
                        ui.label("time scale");
                        ui.add(egui::DragValue::new(&mut clock.time_scale).speed(0.05).range(0.0..=64.0));
                    });
                    ui.horizontal(|ui| {
                        if ui.button(if clock.paused { "run" } else { "pause" }).clicked() {
                            clock.paused = !clock.paused;
                        }
                        if ui.button("step").clicked() {
                            clock.single_step();
                        }
                        if ui.button("reset").clicked() {
                            st.actions.push(UiAction::Reset);
                            st.draft = None;
                        }
                    });
                });
                egui::CollapsingHeader::new("View & numbers").default_open(true).open(force).show(ui, |ui| {
                    ui.horizontal_wrapped(|ui| {
                        for o in SandOverlay::ALL {
                            if ui.selectable_label(v.settings.overlay == o, o.name()).clicked() {
                                v.settings.overlay = o;
                            }
                        }
                    });
                    let (mut parts, mut plants_on) = (v.settings.particles, v.settings.plant_visuals);
                    ui.horizontal(|ui| {
                        ui.checkbox(&mut parts, "particles");
                        ui.checkbox(&mut plants_on, "plant visuals");
                    });
                    if parts != v.settings.particles {
                        v.settings.particles = parts;
                    }
                    if plants_on != v.settings.plant_visuals {
                        v.settings.plant_visuals = plants_on;
                    }
                    ui.add(egui::Slider::new(&mut v.settings.particle_look.density, 0.0..=1.0).text("streak density"));
                    // 0 = a grain's own width (SandParticleUniform::for_grains); wider reads at a distance.
                    let mut width_mm = v.settings.particle_look.width_m * 1e3;
                    if ui.add(egui::Slider::new(&mut width_mm, 0.0..=3.0).text("streak width mm (0: grain)")).changed() {
                        v.settings.particle_look.width_m = width_mm * 1e-3;
                    }
                    // 1 = the grains' own cross-section (render::haze); 0 = off.
                    ui.add(egui::Slider::new(&mut v.settings.terrain_look.haze_strength, 0.0..=3.0).text("saltation haze ×"));
                    ui.add(egui::Slider::new(&mut v.settings.vertical_scale, 0.5..=20.0).text("height ×"));
                    ui.separator();
                    let s = &v.stats.stats;
                    let dt = v.field.map(|f| f.params.dt_s).unwrap_or(0.0);
                    ui.label(format!("frame {:.1} ms · t = {:.1} s · {:?}", v.frame_s * 1e3, s.step as f64 * dt, v.status));
                    ui.label(format!("airborne {} · throttled launches {}", s.counters.airborne(), s.counters.throttled));
                    ui.label(format!("sand {} quanta expected (sculpt +{} −{})", v.stats.expected_sand(), s.sculpt_added, s.sculpt_removed));
                    match st.sand_drift {
                        Some(0) => ui.label("sand drift since start: 0"),
                        Some(d) => ui.colored_label(egui::Color32::LIGHT_RED, format!("sand drift since start: {d}")),
                        None => ui.label("sand drift: waiting for a readback"),
                    };
                    let last = st.flux.back().copied().unwrap_or(0.0);
                    ui.label(format!("flux {last:.3e} kg/m/s"));
                    let (rect, _) = ui.allocate_exact_size(egui::vec2(240.0, 60.0), egui::Sense::hover());
                    let max = st.flux.iter().cloned().fold(1e-9f32, f32::max);
                    let n = st.flux.len().max(2);
                    let pts: Vec<egui::Pos2> = st.flux.iter().enumerate().map(|(i, &q)| egui::pos2(rect.left() + rect.width() * i as f32 / (n - 1) as f32, rect.bottom() - rect.height() * (q / max).clamp(0.0, 1.0))).collect();
                    ui.painter().rect_stroke(rect, 0.0, egui::Stroke::new(1.0, egui::Color32::GRAY), egui::StrokeKind::Inside);
                    ui.painter().add(egui::Shape::line(pts, egui::Stroke::new(1.5, egui::Color32::from_rgb(240, 200, 90))));
                    ui.label(format!("flux over the last {} samples (max {max:.2e})", st.flux.len()));
                });
                egui::CollapsingHeader::new("Files").default_open(false).open(force).show(ui, |ui| {
                    ui.horizontal(|ui| {
                        ui.label("scene");
                        ui.text_edit_singleline(&mut st.scene_path);
                    });
                    ui.horizontal(|ui| {
                        if ui.add_enabled(!v.saving, egui::Button::new("save")).clicked() {
                            st.actions.push(UiAction::Save);
                        }
                        if ui.button("load").clicked() {
                            st.actions.push(UiAction::Load);
                        }
                    });
                    ui.horizontal(|ui| {
                        ui.label("heights");
                        ui.text_edit_singleline(&mut st.heights_path);
                        if ui.button("export PNG").clicked() {
                            st.actions.push(UiAction::ExportHeights);
                        }
                    });
                    ui.horizontal(|ui| {
                        ui.label("screenshot");
                        ui.text_edit_singleline(&mut st.screenshot_path);
                        if ui.button("take").clicked() {
                            st.actions.push(UiAction::Screenshot);
                        }
                    });
                    match &st.message {
                        Some(Ok(m)) => {
                            ui.label(m.as_str());
                        }
                        Some(Err(m)) => {
                            ui.colored_label(egui::Color32::LIGHT_RED, m.as_str());
                        }
                        None => {}
                    }
                });
            });
        })
        .response
        .rect
}

/// Wind arrow, and the selected plant's footprint and wake outline, drawn over the scene.
#[allow(clippy::type_complexity)]
fn scene_overlay(
    mut contexts: EguiContexts,
    ui_state: Res<EditorUi>,
    fields: Query<(Entity, Has<SandEditorTarget>, &SandField, &GlobalTransform, &SandVegetation, &SandSurface)>,
    settings: Res<SandRenderSettings>,
    cams: Query<(&Camera, &GlobalTransform)>,
    plants: Query<(&PlantId, &Plant, &Transform)>,
) -> Result {
    if !ui_state.open {
        return Ok(());
    }
    let Some((_, _, field, field_at, veg, surface)) = fields.iter().min_by_key(|f| (!f.1, f.0)) else { return Ok(()) };
    let frame = crate::plugin::FieldFrame::new(field, field_at);
    let Some((cam, gt)) = cams.iter().filter(|(c, _)| c.is_active).max_by_key(|(c, _)| c.order) else { return Ok(()) };
    let ctx = contexts.ctx_mut()?;
    let painter = ctx.layer_painter(egui::LayerId::new(egui::Order::Background, egui::Id::new("aeolian scene overlay")));
    let vs = settings.vertical_scale;
    let at = |x: f32, z: f32| -> Option<egui::Pos2> {
        let y = surface.height_at(x, z).unwrap_or(0.0) * vs;
        cam.world_to_viewport(gt, frame.to_world(Vec3::new(x, y, z))).ok().map(|p| egui::pos2(p.x, p.y))
    };
    let p = &field.params;
    let dir = (p.wind_direction_deg as f32).to_radians();
    let (wx, wz) = (dir.cos(), dir.sin());
    let size = Vec2::new(p.width as f32, p.height as f32) * p.cell_size_m as f32;
    let c = size / 2.0;
    let len = 0.2 * size.min_element();
    if let (Some(a), Some(b)) = (at(c.x - wx * len, c.y - wz * len), at(c.x + wx * len, c.y + wz * len)) {
        painter.arrow(a, b - a, egui::Stroke::new(3.0, egui::Color32::from_rgb(60, 120, 255)));
        painter.text(b, egui::Align2::LEFT_BOTTOM, format!("u* {:.2} m/s", p.friction_velocity_m_s), egui::FontId::proportional(14.0), egui::Color32::from_rgb(30, 60, 160));
    }
    let Some(id) = ui_state.selected else { return Ok(()) };
    let Some((_, pl, tf)) = plants.iter().find(|(i, _, _)| **i == id) else { return Ok(()) };
    let (px, pz) = (tf.translation.x, tf.translation.z);
    let r = pl.breadth_m as f32 / 2.0;
    let ring: Vec<egui::Pos2> = (0..=32).filter_map(|k| {
        let a = k as f32 / 32.0 * std::f32::consts::TAU;
        at(px + r * a.cos(), pz + r * a.sin())
    }).collect();
    painter.add(egui::Shape::line(ring, egui::Stroke::new(2.0, egui::Color32::YELLOW)));
    // Wake half-width b(x) = √10 β √(x C_d d) out to its end (vegetation::wake_deficit).
    let spec = pl.spec(tf.translation);
    let (cd, d) = (spec.drag(), pl.breadth_m);
    let length = WAKE_LENGTH_HEIGHTS * pl.height_m;
    let mut left = Vec::new();
    let mut right = Vec::new();
    for k in 1..=40 {
        let x = length * k as f64 / 40.0;
        let b = (10f64.sqrt() * WAKE_BETA * (x * cd * d).sqrt()) as f32;
        let (fx, fz) = (px + wx * x as f32, pz + wz * x as f32);
        left.extend(at(fx - wz * b, fz + wx * b));
        right.extend(at(fx + wz * b, fz - wx * b));
    }
    let stroke = egui::Stroke::new(1.5, egui::Color32::from_rgba_unmultiplied(255, 255, 255, 180));
    painter.add(egui::Shape::line(left, stroke));
    painter.add(egui::Shape::line(right, stroke));
    if veg.rejected.iter().any(|_| true) {
        painter.text(egui::pos2(8.0, 60.0), egui::Align2::LEFT_TOP, format!("{} plants left out: {}", veg.rejected.len(), veg.rejected[0]), egui::FontId::proportional(14.0), egui::Color32::RED);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The editor is one panel inside the screen that leaves at least 70 % of it to the scene,
    /// at the lavapipe default 960 × 540 and at 1920 × 1080, with every section open or shut;
    /// the flux plot fits its width.
    #[test]
    fn editor_panel_leaves_the_scene_visible() {
        for (w, h) in [(960.0, 540.0), (1920.0, 1080.0)] {
            for open in [false, true] {
                let ctx = egui::Context::default();
                let mut st = EditorUi { open: true, ..Default::default() };
                let (mut clock, mut settings, stats) = (SandClock::default(), SandRenderSettings::default(), SandStats::default());
                let params = SandParams::default();
                let field = SandField { initial_bed: SandBed::uniform(params.width, params.height, 10), params };
                let mut rect = egui::Rect::NOTHING;
                for frame in 0..3 {
                    let input = egui::RawInput { screen_rect: Some(egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(w, h))), ..Default::default() };
                    if frame == 0 {
                        st.expand_all = Some(open);
                    }
                    let out = ctx.run_ui(input, |ui| {
                        let view = EditorView { field: Some(&field), stats: &stats, status: SandStatus::Idle, clock: &mut clock, settings: &mut settings, frame_s: 0.016, selected: None, saving: false };
                        rect = editor_panel(ui.ctx(), &mut st, view);
                    });
                    out.drop_without_applying_deltas();
                }
                let screen = egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(w, h));
                assert!(screen.contains_rect(rect), "{w}×{h}: panel {rect:?} leaves the screen");
                assert!(rect.width() <= PANEL_MAX_FRACTION * w + 1.0, "{w}×{h}: panel {:.0} px wide", rect.width());
                assert!(rect.width() >= 250.0, "{w}×{h}: panel too narrow for the flux plot ({:.0} px)", rect.width());
            }
        }
    }
}
