//! Gameplay edits of the sand as messages ([`SandEdit`]): craters, footprints and tracks
//! move sand (conserved, `aeolian_model::edit`), `Add` and `Remove` change it (counted as
//! sculpting, so `SandStats::expected_sand` stays exact). Several may come in one frame;
//! they are applied on the GPU in the order sent, before the frame's steps. What happened
//! comes back as [`SandFieldEvent`] messages.

use crate::plugin::{FieldFrame, SandField, SandSculpt, SandStatus};
use aeolian_model::edit::{self, moves_overlap, EditGrid, SandMove, MAX_MOVES_PER_BATCH};
use aeolian_model::sculpt::{raise_lower_delta, Brush, BrushMode};
use aeolian_model::ParamError;
use bevy::prelude::*;

/// One gameplay edit of the sand, in world coordinates (sizes in world metres; a field
/// scaled 2× takes half as many field metres).
#[derive(Message, Clone, Copy, Debug, PartialEq)]
pub struct SandEdit {
    /// The field to edit; `None`: the field whose footprint holds the edit's point.
    pub field: Option<Entity>,
    /// What it does.
    pub kind: SandEditKind,
}

/// What a [`SandEdit`] does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SandEditKind {
    /// A bowl dug out, its sand thrown onto an ejecta blanket out to twice the radius
    /// (`aeolian_model::edit::crater`).
    Crater {
        /// World point of the centre.
        center: Vec3,
        /// Bowl radius, world metres.
        radius_m: f32,
        /// Bowl depth at the centre, world metres.
        depth_m: f32,
    },
    /// A disc pressed down, its sand pushed into a ring around it.
    Footprint {
        /// World point of the centre.
        center: Vec3,
        /// Radius pressed, world metres.
        radius_m: f32,
        /// Depth pressed, world metres.
        depth_m: f32,
    },
    /// A footprint swept along a segment (a wheel or a dragged body), sand into berms.
    Track {
        /// World point where it starts.
        from: Vec3,
        /// World point where it ends.
        to: Vec3,
        /// Half the track's width, world metres.
        half_width_m: f32,
        /// Depth pressed, world metres.
        depth_m: f32,
    },
    /// Sand added: `depth_m` at the centre, falling off to the radius (counted).
    Add {
        /// World point of the centre.
        center: Vec3,
        /// Radius, world metres.
        radius_m: f32,
        /// Sand added at the centre, world metres.
        depth_m: f32,
    },
    /// Sand removed, never below the bedrock (counted).
    Remove {
        /// World point of the centre.
        center: Vec3,
        /// Radius, world metres.
        radius_m: f32,
        /// Sand removed at the centre, world metres.
        depth_m: f32,
    },
}

impl SandEdit {
    /// A crater on the field under `center`.
    pub fn crater(center: Vec3, radius_m: f32, depth_m: f32) -> Self {
        Self { field: None, kind: SandEditKind::Crater { center, radius_m, depth_m } }
    }

    /// A footprint on the field under `center`.
    pub fn footprint(center: Vec3, radius_m: f32, depth_m: f32) -> Self {
        Self { field: None, kind: SandEditKind::Footprint { center, radius_m, depth_m } }
    }

    /// A track from `from` to `to` on the field under `from`.
    pub fn track(from: Vec3, to: Vec3, half_width_m: f32, depth_m: f32) -> Self {
        Self { field: None, kind: SandEditKind::Track { from, to, half_width_m, depth_m } }
    }

    /// The world point that picks the field when none is named.
    fn anchor(&self) -> Vec3 {
        match self.kind {
            SandEditKind::Crater { center, .. } | SandEditKind::Footprint { center, .. } | SandEditKind::Add { center, .. } | SandEditKind::Remove { center, .. } => center,
            SandEditKind::Track { from, .. } => from,
        }
    }
}

/// What happened to a field or a request, as messages (read them after
/// `SandSystems::Readback` for readbacks, after `SandSystems::Prepare` for the rest).
#[derive(Message, Clone, Debug, PartialEq)]
pub enum SandFieldEvent {
    /// The field (re)started with this generation.
    Started {
        /// The field entity.
        field: Entity,
        /// Its new generation (`SandStatus::Running`).
        generation: u32,
    },
    /// The field was refused; nothing runs until it is fixed.
    Refused {
        /// The field entity.
        field: Entity,
        /// Which setting and why.
        error: ParamError,
    },
    /// Heights asked for with `SandReadbackRequest` arrived (`SandHeights`).
    HeightsReady {
        /// The field entity.
        field: Entity,
        /// Steps done when the copy was taken.
        step: u64,
    },
    /// A [`SandEdit`] could not be applied: no field under it, the field is not running, or
    /// its sizes are not finite and positive.
    EditRefused {
        /// The field named or found (None: no field under the edit).
        field: Option<Entity>,
        /// Why.
        reason: String,
    },
}

/// Changes a field's settings live, as a message (see `SandRetune`: wind, grains, laws…;
/// settings that size or seed the buffers are refused with the reason). Several in one
/// frame apply in the order sent — the last one stands; the outcome lands in the field's
/// `SandRetune::result`.
#[derive(Message, Clone, Debug, PartialEq)]
pub struct SandRetuneRequest {
    /// The field; `None`: every field.
    pub field: Option<Entity>,
    /// The new settings.
    pub params: aeolian_model::SandParams,
}

/// Hands this frame's [`SandRetuneRequest`]s to their fields' `SandRetune`.
pub(crate) fn queue_retunes(mut requests: MessageReader<SandRetuneRequest>, mut events: MessageWriter<SandFieldEvent>, mut fields: Query<(Entity, &mut crate::plugin::SandRetune)>) {
    for r in requests.read() {
        let mut found = false;
        for (e, mut retune) in &mut fields {
            if r.field.is_none_or(|f| f == e) {
                retune.request = Some(r.params.clone());
                found = true;
            }
        }
        if !found {
            events.write(SandFieldEvent::EditRefused { field: r.field, reason: "no sand field to retune".into() });
        }
    }
}

/// Per field: conserving moves waiting for the GPU (a frame takes at most
/// [`MAX_MOVES_PER_BATCH`], none sharing a source cell with another of that frame; the rest
/// wait for the next frame, in order).
#[derive(Component, Clone, Debug, Default)]
pub struct SandEditQueue {
    /// Moves not applied yet, in the order sent.
    pub pending: std::collections::VecDeque<SandMove>,
}

impl SandEditQueue {
    /// The moves for this frame, in order: stops at the first that overlaps an earlier one
    /// of the frame or does not fit `capacity` list entries.
    pub fn take_batch(&mut self, mut capacity: usize) -> Vec<SandMove> {
        let mut batch: Vec<SandMove> = Vec::new();
        while let Some(m) = self.pending.front() {
            let size = m.sources.len() + m.dests.len();
            if batch.len() >= MAX_MOVES_PER_BATCH || size > capacity || batch.iter().any(|b| moves_overlap(b, m)) {
                break;
            }
            capacity -= size;
            batch.extend(self.pending.pop_front());
        }
        batch
    }
}

/// Turns this frame's [`SandEdit`] messages into moves and sculpt requests of their fields.
pub(crate) fn queue_edits(
    mut edits: MessageReader<SandEdit>,
    mut events: MessageWriter<SandFieldEvent>,
    mut fields: Query<(Entity, &SandField, &GlobalTransform, &SandStatus, &mut SandEditQueue, &mut SandSculpt)>,
) {
    for e in edits.read() {
        let target = match e.field {
            Some(f) => fields.get(f).ok().map(|_| f),
            None => {
                let p = e.anchor();
                let mut inside: Vec<Entity> = fields.iter().filter(|(_, f, at, ..)| {
                    let fr = FieldFrame::new(f, at);
                    fr.distance_outside(fr.to_field(p)) == 0.0
                }).map(|f| f.0).collect();
                inside.sort();
                inside.first().copied()
            }
        };
        let Some(target) = target else {
            events.write(SandFieldEvent::EditRefused { field: e.field, reason: format!("no sand field {}", if e.field.is_some() { "with that entity" } else { "under the edit" }) });
            continue;
        };
        let Ok((_, field, at, status, mut queue, mut sculpt)) = fields.get_mut(target) else { continue };
        if !matches!(status, SandStatus::Running { .. }) {
            events.write(SandFieldEvent::EditRefused { field: Some(target), reason: "the field is not running".into() });
            continue;
        }
        let frame = FieldFrame::new(field, at);
        let scale = frame.direction_to_world(Vec3::X).length() as f64;
        let to_field = |p: Vec3| {
            let l = frame.to_field(p);
            (l.x as f64, l.z as f64)
        };
        let size = |m: f32| m as f64 / scale;
        let grid = EditGrid::of(&field.params);
        let ok = |vals: &[f32]| vals.iter().all(|v| v.is_finite() && *v > 0.0);
        let refused = |events: &mut MessageWriter<SandFieldEvent>| {
            events.write(SandFieldEvent::EditRefused { field: Some(target), reason: "sizes must be finite and positive".into() });
        };
        match e.kind {
            SandEditKind::Crater { center, radius_m, depth_m } if ok(&[radius_m, depth_m]) => queue.pending.push_back(edit::crater(&grid, to_field(center), size(radius_m), size(depth_m))),
            SandEditKind::Footprint { center, radius_m, depth_m } if ok(&[radius_m, depth_m]) => queue.pending.push_back(edit::footprint(&grid, to_field(center), size(radius_m), size(depth_m))),
            SandEditKind::Track { from, to, half_width_m, depth_m } if ok(&[half_width_m, depth_m]) => queue.pending.push_back(edit::track(&grid, to_field(from), to_field(to), size(half_width_m), size(depth_m))),
            SandEditKind::Add { center, radius_m, depth_m } | SandEditKind::Remove { center, radius_m, depth_m } if ok(&[radius_m, depth_m]) => {
                let mode = if matches!(e.kind, SandEditKind::Add { .. }) { BrushMode::Raise } else { BrushMode::Lower };
                let brush = Brush { mode, center_m: to_field(center), radius_m: size(radius_m), amount_m: size(depth_m) };
                let p = &field.params;
                sculpt.pending.extend(raise_lower_delta(p.width, p.height, p.cell_size_m, p.advanced.sand_quantum_m, &brush));
            }
            _ => refused(&mut events),
        }
        // An edit that finds no sand or no room is no error: it moves nothing.
        queue.pending.retain(|m| !m.is_empty());
    }
}
