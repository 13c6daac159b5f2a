//! Recorders watch an episode as it runs: videos, datasets. They are wrappers around the
//! loop, not flags inside the environment.

use dataset::Rollout;
use glam::Vec3A;
use render::{Frame, GifWriter, draw_world_points};

use crate::env::{Action, ClothFoldEnv, EnvError, Observation, Step};

/// Something that watches an episode. Every method has a do-nothing default.
pub trait Recorder {
    /// After `reset`, with the first observation.
    fn on_reset(&mut self, _env: &mut ClothFoldEnv, _obs: &Observation) -> Result<(), EnvError> {
        Ok(())
    }
    /// True when [`on_frame`](Self::on_frame) should be called after every physics frame.
    fn wants_frames(&self) -> bool {
        false
    }
    /// After every physics frame (only when [`wants_frames`](Self::wants_frames)).
    fn on_frame(&mut self, _env: &mut ClothFoldEnv) -> Result<(), EnvError> {
        Ok(())
    }
    /// After every env step, with the action taken and its result.
    fn on_step(
        &mut self,
        _env: &mut ClothFoldEnv,
        _action: &Action,
        _step: &Step,
    ) -> Result<(), EnvError> {
        Ok(())
    }
}

/// Records nothing.
impl Recorder for () {}

/// A borrowed recorder records as itself (so one can be lent to a pair and kept).
impl<R: Recorder + ?Sized> Recorder for &mut R {
    fn on_reset(&mut self, env: &mut ClothFoldEnv, obs: &Observation) -> Result<(), EnvError> {
        (**self).on_reset(env, obs)
    }
    fn wants_frames(&self) -> bool {
        (**self).wants_frames()
    }
    fn on_frame(&mut self, env: &mut ClothFoldEnv) -> Result<(), EnvError> {
        (**self).on_frame(env)
    }
    fn on_step(
        &mut self,
        env: &mut ClothFoldEnv,
        action: &Action,
        step: &Step,
    ) -> Result<(), EnvError> {
        (**self).on_step(env, action, step)
    }
}

/// A recorder that may be absent records when it is there (one type for "record" and
/// "don't" in the same batch of episodes).
impl<R: Recorder> Recorder for Option<R> {
    fn on_reset(&mut self, env: &mut ClothFoldEnv, obs: &Observation) -> Result<(), EnvError> {
        self.as_mut().map_or(Ok(()), |r| r.on_reset(env, obs))
    }
    fn wants_frames(&self) -> bool {
        self.as_ref().is_some_and(R::wants_frames)
    }
    fn on_frame(&mut self, env: &mut ClothFoldEnv) -> Result<(), EnvError> {
        self.as_mut().map_or(Ok(()), |r| r.on_frame(env))
    }
    fn on_step(
        &mut self,
        env: &mut ClothFoldEnv,
        action: &Action,
        step: &Step,
    ) -> Result<(), EnvError> {
        self.as_mut()
            .map_or(Ok(()), |r| r.on_step(env, action, step))
    }
}

/// Forwards to several recorders in order.
impl<A: Recorder, B: Recorder> Recorder for (A, B) {
    fn on_reset(&mut self, env: &mut ClothFoldEnv, obs: &Observation) -> Result<(), EnvError> {
        self.0.on_reset(env, obs)?;
        self.1.on_reset(env, obs)
    }
    fn wants_frames(&self) -> bool {
        self.0.wants_frames() || self.1.wants_frames()
    }
    fn on_frame(&mut self, env: &mut ClothFoldEnv) -> Result<(), EnvError> {
        if self.0.wants_frames() {
            self.0.on_frame(env)?;
        }
        if self.1.wants_frames() {
            self.1.on_frame(env)?;
        }
        Ok(())
    }
    fn on_step(
        &mut self,
        env: &mut ClothFoldEnv,
        action: &Action,
        step: &Step,
    ) -> Result<(), EnvError> {
        self.0.on_step(env, action, step)?;
        self.1.on_step(env, action, step)
    }
}

/// How often a video takes a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VideoEvery {
    /// Every physics frame (8 per env step by default).
    Frame,
    /// Once per env step.
    Step,
}

/// Renders the episode into an animated GIF, optionally with the keypoints drawn on.
pub struct VideoRecorder {
    gif: Option<GifWriter>,
    size_px: usize,
    every: VideoEvery,
    keypoints: bool,
    last: Option<Frame>,
}

impl VideoRecorder {
    /// A recorder of `size_px` square frames; `gif` is where to write them (None to keep only
    /// the last frame, e.g. for a final picture).
    pub fn new(gif: Option<GifWriter>, size_px: usize, every: VideoEvery, keypoints: bool) -> Self {
        Self {
            gif,
            size_px,
            every,
            keypoints,
            last: None,
        }
    }

    fn capture(&mut self, env: &mut ClothFoldEnv) -> Result<(), EnvError> {
        let mut frame = env.render_frame(self.size_px, self.size_px)?;
        if self.keypoints {
            draw_keypoints(env, &mut frame);
        }
        if let Some(gif) = &mut self.gif {
            gif.push(&frame)?;
        }
        self.last = Some(frame);
        Ok(())
    }

    /// Finishes the GIF (if any) and returns the last frame taken.
    pub fn finish(self) -> Result<Option<Frame>, EnvError> {
        if let Some(gif) = self.gif {
            gif.finish()?;
        }
        Ok(self.last)
    }
}

impl Recorder for VideoRecorder {
    fn on_reset(&mut self, env: &mut ClothFoldEnv, _obs: &Observation) -> Result<(), EnvError> {
        self.capture(env)
    }
    fn wants_frames(&self) -> bool {
        self.every == VideoEvery::Frame
    }
    fn on_frame(&mut self, env: &mut ClothFoldEnv) -> Result<(), EnvError> {
        self.capture(env)
    }
    fn on_step(&mut self, env: &mut ClothFoldEnv, _a: &Action, _s: &Step) -> Result<(), EnvError> {
        match self.every {
            VideoEvery::Step => self.capture(env),
            // The step's last frame was taken by `on_frame`.
            VideoEvery::Frame => Ok(()),
        }
    }
}

/// Draws the keypoints (cyan) and picker centres (yellow) of the current state on `frame`.
pub fn draw_keypoints(env: &ClothFoldEnv, frame: &mut Frame) {
    let pos = env.sim().positions();
    let points: Vec<Vec3A> = env.keypoint_indices().iter().map(|&i| pos[i]).collect();
    let pickers: Vec<Vec3A> = env.sim().pickers().iter().map(|p| p.pos).collect();
    let camera = env.renderer().camera();
    let radius = (frame.width as f32 / 128.0).max(1.0);
    draw_world_points(frame, camera, &points, [0, 230, 255], radius);
    draw_world_points(frame, camera, &pickers, [255, 220, 0], radius * 1.5);
}

/// Builds a [`dataset::Rollout`] from an episode: images (if rendered), actions, rewards,
/// keypoints and performance after every step, and every particle and what the pickers hold
/// in the `particles` observation mode.
#[derive(Default)]
pub struct RolloutRecorder {
    rollout: Rollout,
}

impl RolloutRecorder {
    /// An empty recorder.
    pub fn new() -> Self {
        Self::default()
    }

    /// The recorded rollout.
    pub fn into_rollout(self) -> Rollout {
        self.rollout
    }
}

impl Recorder for RolloutRecorder {
    fn on_reset(&mut self, env: &mut ClothFoldEnv, obs: &Observation) -> Result<(), EnvError> {
        let r = &mut self.rollout;
        *r = Rollout::default();
        r.action_dim = crate::ACTION_DIM;
        r.keypoint_dim = obs.keypoints.len();
        r.initial_keypoints = obs.keypoints.clone();
        if let Some(rgb) = &obs.rgb {
            r.image_hw = env.image_hw();
            r.initial_observation = rgb.clone();
        }
        if let Some(p) = &obs.particles {
            r.num_particles = p.len();
            r.particles = p.positions.clone();
            r.pickers = p.pickers.as_flattened().to_vec();
        }
        Ok(())
    }
    fn on_step(
        &mut self,
        _env: &mut ClothFoldEnv,
        action: &Action,
        step: &Step,
    ) -> Result<(), EnvError> {
        let r = &mut self.rollout;
        if let Some(rgb) = &step.obs.rgb {
            r.observations.extend_from_slice(rgb);
        }
        r.actions.extend_from_slice(action);
        r.rewards.push(step.reward);
        r.terminals.push(step.terminated || step.truncated);
        r.keypoints.extend_from_slice(&step.obs.keypoints);
        r.performance.push(step.info.performance);
        r.normalized_performance
            .push(step.info.normalized_performance);
        if let Some(p) = &step.obs.particles {
            r.particles.extend_from_slice(&p.positions);
            r.held.extend_from_slice(&p.held);
            r.pickers.extend_from_slice(p.pickers.as_flattened());
        }
        Ok(())
    }
}
