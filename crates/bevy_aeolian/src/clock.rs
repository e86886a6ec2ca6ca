//! The simulation clock: how frames turn into whole steps of each field's `dt_s`.
//!
//! One [`SandClock`] paces every field (pause, time scale, steps per frame are shared, like
//! `Time<Virtual>`); each field keeps its own remainder and sand time ([`SandFieldTime`]),
//! since fields may step with different `dt_s`. `Time<Sand>` is the sand time of the first
//! running field (the lowest entity), for games with one field.

use bevy::prelude::*;

/// How the [`SandClock`] turns frames into steps.
#[derive(Clone, Copy, Debug, PartialEq, Reflect)]
pub enum SandPacing {
    /// Steps follow `Time<Virtual>` scaled by [`SandClock::time_scale`]: each field adds the
    /// frame's virtual delta and runs the whole steps of its `dt_s` that it holds, at most
    /// `max_steps_per_frame`; a backlog beyond that is dropped and counted
    /// ([`SandClock::dropped_steps`]), never run late. Pausing `Time<Virtual>` pauses the sand.
    /// The same wall time gives the same number of steps at any frame rate.
    RealTime {
        /// Most steps one field runs in one frame.
        max_steps_per_frame: u32,
    },
    /// `substeps_per_frame × time_scale` steps every frame, whatever the frame took: exact step
    /// counts for headless runs, tests and benchmarks.
    StepsPerFrame,
}

/// The simulation clock of all fields. The default follows real (virtual) time; headless
/// apps step a fixed number of steps per frame.
#[derive(Resource, Clone, Debug, Reflect)]
#[reflect(Resource)]
pub struct SandClock {
    /// No steps run (single steps still do).
    pub paused: bool,
    /// How frames turn into steps.
    pub pacing: SandPacing,
    /// Steps per frame at `time_scale` 1 under [`SandPacing::StepsPerFrame`].
    pub substeps_per_frame: u32,
    /// Simulated seconds per virtual second (real time) or multiplier of the steps per frame.
    pub time_scale: f64,
    /// When set, stop after this many more steps (headless runs and tests). With several
    /// fields each runs at most this many; it counts down by the most any field ran.
    pub remaining_steps: Option<u64>,
    /// Under [`SandPacing::RealTime`]: adapt `max_steps_per_frame` so that frames take about
    /// this long (seconds of real time; the cap shrinks when frames run over, grows while
    /// steps are being dropped and frames are short). None: the cap stays as set.
    pub frame_budget_s: Option<f64>,
    /// Steps the real-time clock wanted but did not run (cap reached), summed over fields,
    /// since the app started.
    pub dropped_steps: u64,
    single_steps: u32,
    accumulator: f64,
}

/// Default cap on steps per frame under real-time pacing: 8 steps of 5 ms is 40 ms of sand
/// per frame, real time at 25 frames per second and more.
pub const DEFAULT_MAX_STEPS_PER_FRAME: u32 = 8;

impl Default for SandClock {
    fn default() -> Self {
        Self {
            paused: false,
            pacing: SandPacing::RealTime { max_steps_per_frame: DEFAULT_MAX_STEPS_PER_FRAME },
            substeps_per_frame: DEFAULT_MAX_STEPS_PER_FRAME,
            time_scale: 1.0,
            remaining_steps: None,
            frame_budget_s: None,
            dropped_steps: 0,
            single_steps: 0,
            accumulator: 0.0,
        }
    }
}

impl SandClock {
    /// A clock that runs `n` steps per frame (see [`SandPacing::StepsPerFrame`]).
    pub fn steps_per_frame(n: u32) -> Self {
        Self { pacing: SandPacing::StepsPerFrame, substeps_per_frame: n, ..default() }
    }

    /// A real-time clock capped at `max_steps_per_frame`, adapting the cap to `frame_budget_s`
    /// when given (see [`Self::frame_budget_s`]).
    pub fn real_time(max_steps_per_frame: u32, frame_budget_s: Option<f64>) -> Self {
        Self { pacing: SandPacing::RealTime { max_steps_per_frame }, frame_budget_s, ..default() }
    }

    /// Runs exactly one step on the next frame, paused or not.
    pub fn single_step(&mut self) {
        self.single_steps += 1;
    }

    /// The steps per frame the clock may run now: the cap under real time, the fixed count
    /// otherwise.
    pub fn steps_cap(&self) -> u32 {
        match self.pacing {
            SandPacing::RealTime { max_steps_per_frame } => max_steps_per_frame,
            SandPacing::StepsPerFrame => self.substeps_per_frame,
        }
    }

    /// Steps for a frame whose virtual time advanced by `virtual_delta_s`, for one field with
    /// steps of `dt_s` (the clock's own remainder; the plugin keeps one per field).
    pub fn take_steps(&mut self, virtual_delta_s: f64, dt_s: f64) -> u32 {
        let single = self.begin_frame();
        let mut acc = self.accumulator;
        let n = self.steps_for(&mut acc, single, virtual_delta_s, dt_s);
        self.accumulator = acc;
        self.end_frame(n);
        n
    }

    /// Starts a frame: the single steps asked for since the last one.
    pub(crate) fn begin_frame(&mut self) -> u32 {
        std::mem::take(&mut self.single_steps)
    }

    /// Steps of one field this frame, from its remainder `acc` (see [`Self::take_steps`]).
    pub(crate) fn steps_for(&mut self, acc: &mut f64, single: u32, virtual_delta_s: f64, dt_s: f64) -> u32 {
        let mut n = single;
        if !self.paused && self.time_scale.is_finite() && self.time_scale > 0.0 {
            let want = match self.pacing {
                SandPacing::StepsPerFrame => self.substeps_per_frame as f64 * self.time_scale,
                SandPacing::RealTime { .. } if dt_s > 0.0 && virtual_delta_s.is_finite() => virtual_delta_s.max(0.0) * self.time_scale / dt_s,
                SandPacing::RealTime { .. } => 0.0,
            };
            *acc += want;
            let whole = acc.floor().min(1.0e9);
            *acc -= whole;
            let mut whole = whole as u64;
            if let SandPacing::RealTime { max_steps_per_frame } = self.pacing {
                if whole > max_steps_per_frame as u64 {
                    self.dropped_steps += whole - max_steps_per_frame as u64;
                    whole = max_steps_per_frame as u64;
                }
            }
            n = n.saturating_add(whole.min(u32::MAX as u64) as u32);
        }
        match self.remaining_steps {
            Some(rem) => (n as u64).min(rem) as u32,
            None => n,
        }
    }

    /// Ends a frame in which the busiest field ran `ran` steps.
    pub(crate) fn end_frame(&mut self, ran: u32) {
        if let Some(rem) = self.remaining_steps.as_mut() {
            *rem -= (ran as u64).min(*rem);
        }
    }

    /// Under real-time pacing with a [`Self::frame_budget_s`]: moves the cap towards the
    /// budget after a frame of `frame_s` real seconds, in proportion to how far the frame was
    /// from it — fewer steps by the overshoot's share (at least one) when the frame ran over,
    /// more by the headroom's share (at least one, at most a quarter) while steps are being
    /// dropped and the frame was under it. Near the budget the cap barely moves, so one noisy
    /// frame no longer cuts a quarter of the steps; far under it (steps that cost little, as on a
    /// calm field where the frame is all drawing) the cap grows by a quarter a frame until the
    /// sand keeps real time.
    pub fn adapt_to_frame_time(&mut self, frame_s: f64, dropping: bool) {
        let (Some(budget), SandPacing::RealTime { max_steps_per_frame }) = (self.frame_budget_s, &mut self.pacing) else { return };
        if !(frame_s.is_finite() && frame_s > 0.0 && budget > 0.0) {
            return;
        }
        let cap = *max_steps_per_frame as f64;
        if frame_s > budget {
            let fewer = (cap * (1.0 - budget / frame_s)).ceil().max(1.0);
            *max_steps_per_frame = (cap - fewer).max(1.0) as u32;
        } else if dropping {
            let more = (cap * (budget / frame_s - 1.0).min(0.25)).floor().max(1.0);
            *max_steps_per_frame = (cap + more).min(100_000.0) as u32;
        }
    }
}

/// Simulated sand time, as a `Time<Sand>` resource: the time of the first running field (the
/// lowest entity; see [`SandFieldTime`] for each field's own). It advances by the steps
/// recorded each frame (steps × `dt_s`), so `elapsed()` is the simulated time of that field
/// and `delta()` the sand time of the last frame. Restarts at zero when that field restarts.
#[derive(Clone, Copy, Debug, Default, Reflect)]
pub struct Sand {
    /// Steps recorded since the field started.
    pub steps: u64,
    /// Sand seconds per real second over the last ~2 s of frames (the honest speed readout).
    pub speed: f64,
}

/// One field's sand time: steps recorded since it (re)started, simulated seconds, and the
/// speed readout (sand seconds per real second over the last ~2 s).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Reflect)]
#[reflect(Component)]
pub struct SandFieldTime {
    /// Steps recorded since the field started.
    pub steps: u64,
    /// Simulated seconds since the field started.
    pub elapsed_s: f64,
    /// Steps recorded this frame.
    pub steps_this_frame: u32,
    /// Sand seconds per real second over the last ~2 s of frames.
    pub speed: f64,
    accumulator: f64,
    window_sand_s: f64,
    window_real_s: f64,
}

impl SandFieldTime {
    /// Records a frame of `n` steps of `dt_s` that took `real_s` of real time.
    pub(crate) fn advance(&mut self, n: u32, dt_s: f64, real_s: f64) {
        let sand_dt = n as f64 * dt_s;
        self.steps += n as u64;
        self.steps_this_frame = n;
        self.elapsed_s += sand_dt;
        self.window_sand_s += sand_dt;
        self.window_real_s += real_s;
        if self.window_real_s >= 2.0 {
            self.speed = self.window_sand_s / self.window_real_s;
            self.window_sand_s = 0.0;
            self.window_real_s = 0.0;
        }
    }

    pub(crate) fn accumulator(&mut self) -> &mut f64 {
        &mut self.accumulator
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cap under a frame of `draw + step × n` seconds with ±15 % of deterministic noise
    /// (a VM's spread), 5 ms steps, budget 0.25 s: over the last 200 of 400 frames, the mean
    /// frame, the mean steps per frame and the sand's speed (sand seconds per real second).
    fn paced(draw: f64, step: f64) -> (f64, f64, f64) {
        let mut clock = SandClock::real_time(8, Some(0.25));
        let (mut acc, mut frame) = (0.0, 0.1);
        let (mut sum_frame, mut sum_steps, mut sand) = (0.0, 0.0, 0.0);
        for i in 0..400u32 {
            let single = clock.begin_frame();
            let dropped = clock.dropped_steps;
            let n = clock.steps_for(&mut acc, single, frame, 0.005);
            clock.end_frame(n);
            let noise = 1.0 + 0.15 * (2.0 * (aeolian_model::rng::hash4(7, i, 0, 0) as f64 / u32::MAX as f64) - 1.0);
            frame = (draw + step * n as f64) * noise;
            clock.adapt_to_frame_time(frame, clock.dropped_steps > dropped);
            if i >= 200 {
                sum_frame += frame;
                sum_steps += n as f64;
                sand += n as f64 * 0.005;
            }
        }
        (sum_frame / 200.0, sum_steps / 200.0, sand / sum_frame)
    }

    /// The frame-budget pacing uses the budget: with costly steps (lavapipe's Demo 1: 92 ms of
    /// drawing, 8 ms a step) the mean frame sits near the budget and the steps near what it
    /// allows ((0.25 − 0.092) / 0.008 ≈ 20: here 19.5, mean frame 0.247 s); with nearly free
    /// steps (a calm field, the frame all drawing: 225 ms, as Demo 4 on lavapipe) the sand keeps
    /// real time (0.98×). The controller before (−25 % for any frame over the budget, +1 a
    /// frame under it) gave 16.8 steps (mean frame 0.226 s) and 0.37× in the first case and
    /// 0.37× in the second, where every noisy frame over the budget cut a quarter of the steps.
    #[test]
    fn the_frame_budget_is_used() {
        let (frame, steps, speed) = paced(0.092, 0.008);
        assert!((0.22..0.26).contains(&frame) && steps > 18.5, "costly steps: mean frame {frame:.3} s, {steps:.1} steps per frame, {speed:.2}x");
        let (frame, steps, speed) = paced(0.225, 0.0002);
        assert!(speed > 0.95, "free steps: mean frame {frame:.3} s, {steps:.1} steps per frame, sand at {speed:.2}x real time");
    }

    /// Two fields with different steps share one clock: each keeps its own remainder, the
    /// backlog of each is dropped and counted, and `remaining_steps` bounds both.
    #[test]
    fn one_clock_paces_fields_with_different_steps() {
        let mut clock = SandClock::real_time(1000, None);
        let (mut a, mut b) = (0.0, 0.0);
        let (mut na, mut nb) = (0u32, 0u32);
        for _ in 0..144 {
            let single = clock.begin_frame();
            let x = clock.steps_for(&mut a, single, 1.0 / 144.0, 0.005);
            let y = clock.steps_for(&mut b, single, 1.0 / 144.0, 0.002);
            clock.end_frame(x.max(y));
            na += x;
            nb += y;
        }
        assert!((na as i64 - 200).abs() <= 1 && (nb as i64 - 500).abs() <= 1, "{na} {nb}");
        assert_eq!(clock.dropped_steps, 0);
        clock.remaining_steps = Some(3);
        clock.pacing = SandPacing::StepsPerFrame;
        clock.substeps_per_frame = 5;
        let single = clock.begin_frame();
        let (x, y) = (clock.steps_for(&mut a, single, 0.0, 0.005), clock.steps_for(&mut b, single, 0.0, 0.002));
        clock.end_frame(x.max(y));
        assert_eq!((x, y, clock.remaining_steps), (3, 3, Some(0)));
    }
}
