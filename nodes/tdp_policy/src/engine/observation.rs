//! The observation: frames and states kept in histories, frames encoded when they
//! arrive (off the critical path), and the observation steps of a chunk.

use std::time::Instant;

use tch::Tensor;
use tdp_geometry::fr3::JOINTS;
use tdp_model::policy::{Camera, ObsFeatures};

use super::status::push_recent;
use super::Engine;
use crate::command::Refusal;

pub(super) struct Frame {
    pub rgb: Vec<u8>,
    pub features: Option<Tensor>,
    /// When the frame reached us (wall clock), for the arrival → chunk latency.
    pub arrived: Instant,
}

/// Per-observation-step inputs found in the histories.
pub(super) struct Step {
    pub front_ns: i64,
    pub wrist_ns: i64,
    pub state: [f64; JOINTS + 1],
}

impl Engine {
    /// Whether a frame can be one of the next chunk's observation steps other than the
    /// newest front frame (which triggers the chunk and is encoded then): only those are
    /// encoded on arrival, so a waiting or refusing policy spends no CPU on frames.
    pub(super) fn may_be_observed(&self, camera: Camera, stamp_ns: i64) -> bool {
        let Some(next) = self.next_obs_ns else {
            return false;
        };
        let now_ns = self.now_ns();
        if now_ns - stamp_ns > (self.v.config.safety.watchdog_ms * 1e6) as i64
            || self.gate_inputs(now_ns).is_err()
        {
            return false;
        }
        // Older steps: the frame nearest to their time, which is within half the
        // tolerance (a 30 Hz camera has one there); the newest wrist frames.
        let tol = self.image_tolerance_ns();
        let older_steps =
            (1..self.n_obs as i64).any(|k| (stamp_ns - (next - k * self.dt_ns)).abs() <= tol / 2);
        older_steps || (camera == Camera::Wrist && stamp_ns >= next - tol)
    }

    /// Whether [`Self::idle_work`] has frames to encode.
    pub fn has_idle_work(&self) -> bool {
        !self.to_encode.is_empty()
    }

    /// Encodes one frame that may be part of the next observation; the node calls this
    /// when no input is waiting.
    pub fn idle_work(&mut self) {
        while let Some((camera, stamp_ns)) = self.to_encode.pop_front() {
            if !self.may_be_observed(camera, stamp_ns) {
                continue;
            }
            if let Err(e) = self.encode(camera, stamp_ns) {
                tracing::error!("encoding a {} frame: {e}", camera.name());
            }
            return;
        }
    }

    pub(super) fn image_tolerance_ns(&self) -> i64 {
        (self.v.config.observation.image_tolerance_ms * 1e6) as i64
    }

    pub(super) fn encode(&mut self, camera: Camera, stamp_ns: i64) -> Result<(), String> {
        let (w, h) = self.image_size;
        let Some(frame) = self.frames[camera as usize].get_mut(stamp_ns) else {
            return Err("frame no longer in the history".into());
        };
        if frame.features.is_none() {
            let f = self
                .policy
                .encode_camera(camera, &frame.rgb, w, h)
                .map_err(|e| e.to_string())?;
            frame.features = Some(f);
        }
        Ok(())
    }

    pub(super) fn steps(&self, t_ns: i64) -> Result<Vec<Step>, Refusal> {
        let obs = &self.v.config.observation;
        let tol = |ms: f64| (ms * 1e6) as i64;
        (0..self.n_obs)
            .map(|k| {
                let back = (self.n_obs - 1 - k) as i64 * self.dt_ns;
                let at = t_ns - back;
                let missing = |what| Refusal::NoObservation {
                    what,
                    at_ms: back as f64 * 1e-6,
                };
                let front = self.frames[0]
                    .nearest(at, tol(obs.image_tolerance_ms))
                    .ok_or(missing("front image"))?;
                // The wrist frame nearest in time, as the dataset pairs them, even when
                // an older one is already encoded: which frames happen to be encoded
                // depends on the machine's load, and the observation must not.
                let wrist = self.frames[1]
                    .nearest(at, tol(obs.image_tolerance_ms))
                    .ok_or(missing("wrist image"))?;
                let arm = self
                    .arm
                    .nearest(at, tol(obs.joint_tolerance_ms))
                    .ok_or(missing("arm joint state"))?;
                let width = self
                    .gripper
                    .nearest(at, tol(obs.gripper_tolerance_ms))
                    .ok_or(missing("gripper state"))?;
                let mut state = [0.0; JOINTS + 1];
                state[..JOINTS].copy_from_slice(&arm.1);
                state[JOINTS] = width.1;
                Ok(Step {
                    front_ns: front.0,
                    wrist_ns: wrist.0,
                    state,
                })
            })
            .collect()
    }

    pub(super) fn sample(&mut self, steps: &[Step]) -> Result<Vec<Vec<f64>>, Refusal> {
        let started = Instant::now();
        for (k, s) in steps.iter().enumerate() {
            for (camera, stamp_ns) in [(Camera::Front, s.front_ns), (Camera::Wrist, s.wrist_ns)] {
                let ready = self.frames[camera as usize]
                    .nearest(stamp_ns, 0)
                    .is_some_and(|(_, f)| f.features.is_some());
                if !ready {
                    tracing::debug!("encoding {} frame {stamp_ns} of step {k} on the critical path (next was {:?})", camera.name(), self.next_obs_ns);
                }
                self.encode(camera, stamp_ns).map_err(Refusal::Inference)?;
            }
        }
        push_recent(
            &mut self.stats.encode_ms,
            started.elapsed().as_secs_f64() * 1e3,
        );
        let features = |cam: usize, stamp_ns: i64| -> Result<Tensor, Refusal> {
            self.frames[cam]
                .nearest(stamp_ns, 0)
                .and_then(|(_, f)| f.features.as_ref().map(Tensor::shallow_clone))
                .ok_or_else(|| Refusal::Inference("encoded frame missing".into()))
        };
        let obs = steps
            .iter()
            .map(|s| {
                Ok(ObsFeatures {
                    front: features(0, s.front_ns)?,
                    wrist: features(1, s.wrist_ns)?,
                })
            })
            .collect::<Result<Vec<_>, Refusal>>()?;
        let states: Vec<&[f64]> = steps.iter().map(|s| &s.state[..]).collect();
        let noise = self
            .policy
            .noise(self.v.config.sampling.seed + self.chunk_index)
            * self.v.config.sampling.noise_scale;
        self.chunk_index += 1;
        let chunk = self
            .policy
            .sample(&obs, &states, &noise)
            .map_err(|e| Refusal::Inference(e.to_string()))?;
        Ok(chunk.actions)
    }
}
