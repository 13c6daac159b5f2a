//! `dataset`: rollouts stored as compressed `.npz` files with the keys the PyTorch World
//! Models code reads (`observations`, `actions`, `rewards`, `terminals`) plus clothwm's own,
//! and dataset directories of such files with a `manifest.json`.
//!
//! - [`Rollout`] is one episode in memory; [`Rollout::write_npz`] / [`Rollout::read_npz`] move
//!   it to and from a `.npz` file (see [`npz`] for the exact layout and what is accepted).
//! - [`DatasetWriter`] fills a directory (`rollout_000000.npz`, ..., `manifest.json`);
//!   [`Dataset`] opens one, with or without a manifest.
//!
//! No numpy is needed: the `.npy` header is written and parsed here (`npy` module), the zip
//! container is the `zip` crate with deflate only.

mod dir;
mod error;
mod npy;
pub mod npz;

pub use dir::{Dataset, DatasetWriter, MANIFEST_FILE, Manifest, WriteMode, rollout_file_name};
pub use error::{DatasetError, Result};
pub use npz::NpzOptions;

/// Colour channels per pixel in `observations` (RGB).
pub const CHANNELS: usize = 3;

/// Columns of `held`: one per picker.
pub const PICKERS: usize = 2;

/// One episode, as stored on disk. `T` is the number of env steps.
///
/// Layout invariants (checked by [`Rollout::layout_problem`] before writing and after reading):
/// `T = rewards.len()`; `terminals` has `T` entries and `actions` `T × action_dim`.
/// Images are either absent (`image_hw == [0, 0]`, both image vectors empty) or present
/// (`observations` has `T × H × W × 3` bytes, `initial_observation` is empty or `H × W × 3`).
/// Keypoints likewise: absent (`keypoint_dim == 0`, both empty) or present (`keypoints` is
/// `T × K`, `initial_keypoints` empty or `K`). `performance` and `normalized_performance` are
/// each empty or `T` long. Particles are absent (`num_particles == 0`, `particles` and `held`
/// empty) or present (`particles` is `(T + 1) × N × 3`, `pickers` `(T + 1) × 2 × 3`, `held`
/// `T × 2`, each entry a particle index below `N` or −1).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rollout {
    /// Observations after each step, `T × H × W × 3` u8, row-major (`observations`).
    pub observations: Vec<u8>,
    /// Image height and width in pixels.
    pub image_hw: [usize; 2],
    /// Observation before the first step, `H × W × 3` u8 (`initial_observation`).
    pub initial_observation: Vec<u8>,
    /// Actions, `T × A` f32 (`actions`).
    pub actions: Vec<f32>,
    /// Action dimension `A` (8 for two pickers).
    pub action_dim: usize,
    /// Rewards, `T` f32 (`rewards`).
    pub rewards: Vec<f32>,
    /// Episode ended after this step, `T` bool (`terminals`).
    pub terminals: Vec<bool>,
    /// Keypoint observations after each step, `T × K` f32 (`keypoints`).
    pub keypoints: Vec<f32>,
    /// Keypoints before the first step, `K` f32 (`initial_keypoints`).
    pub initial_keypoints: Vec<f32>,
    /// Keypoint dimension `K` (78 by default).
    pub keypoint_dim: usize,
    /// Performance after each step, `T` f32 (`performance`).
    pub performance: Vec<f32>,
    /// Normalised performance after each step, `T` f32 (`normalized_performance`).
    pub normalized_performance: Vec<f32>,
    /// Every particle's position before the first step and after each step,
    /// `(T + 1) × N × 3` f32, metres (`particles`).
    pub particles: Vec<f32>,
    /// Particles `N` of the cloth (0 when particles are not stored).
    pub num_particles: usize,
    /// The particle each picker holds after each step, −1 for none, `T × 2` i32 (`held`).
    pub held: Vec<i32>,
    /// The pickers' centres before the first step and after each step, `(T + 1) × 2 × 3`
    /// f32, metres (`pickers`), stored with the particles.
    pub pickers: Vec<f32>,
}

impl Rollout {
    /// Number of env steps `T`.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// True when the rollout has no steps.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// True when images are stored (`image_hw` is not `[0, 0]`).
    pub fn has_images(&self) -> bool {
        self.image_hw != [0, 0]
    }

    /// True when keypoints are stored (`keypoint_dim > 0`).
    pub fn has_keypoints(&self) -> bool {
        self.keypoint_dim > 0
    }

    /// Bytes in one `H × W × 3` frame (0 without images).
    pub fn frame_len(&self) -> usize {
        self.image_hw[0] * self.image_hw[1] * CHANNELS
    }

    /// The `H × W × 3` frame observed after step `t`, if images are stored and `t < T`.
    pub fn observation(&self, t: usize) -> Option<&[u8]> {
        row(&self.observations, self.frame_len(), t)
    }

    /// The action taken at step `t` (`A` floats), if `t < T`.
    pub fn action(&self, t: usize) -> Option<&[f32]> {
        if t >= self.len() {
            return None;
        }
        row(&self.actions, self.action_dim, t).or(Some(&[]))
    }

    /// The keypoint vector observed after step `t` (`K` floats), if stored and `t < T`.
    pub fn keypoints_at(&self, t: usize) -> Option<&[f32]> {
        row(&self.keypoints, self.keypoint_dim, t)
    }

    /// True when particles are stored (`num_particles > 0`).
    pub fn has_particles(&self) -> bool {
        self.num_particles > 0
    }

    /// Every particle's position (`N × 3` floats) before step `t`: `t = 0` is the start,
    /// `t = T` the end; None when particles are not stored or `t > T`.
    pub fn particles_at(&self, t: usize) -> Option<&[f32]> {
        row(&self.particles, self.num_particles * 3, t)
    }

    /// The pickers' centres (`2 × 3` floats) before step `t`, as [`particles_at`](Self::particles_at).
    pub fn pickers_at(&self, t: usize) -> Option<&[f32]> {
        row(&self.pickers, PICKERS * 3, t)
    }

    /// The particle each picker holds after step `t` (−1 for none), if stored and `t < T`.
    pub fn held_at(&self, t: usize) -> Option<&[i32]> {
        row(&self.held, PICKERS, t)
    }

    /// Describes the first violated layout invariant (see the type's docs), or `None` when
    /// the rollout is consistent and can be written.
    pub fn layout_problem(&self) -> Option<String> {
        let t = self.len();
        let expect = |what: &str, len: usize, want: &str, want_len: Option<usize>| {
            if want_len == Some(len) {
                None
            } else {
                Some(format!("{what} has {len} elements, expected {want}"))
            }
        };
        let either = |a: usize, b: usize| move |len: usize| (len == a || len == b).then_some(len);
        let [h, w] = self.image_hw;
        let frame = self.frame_len();
        let k = self.keypoint_dim;
        let a = self.action_dim;
        let n = self.num_particles;
        let checks = [
            expect(
                "terminals",
                self.terminals.len(),
                &format!("T = {t}"),
                Some(t),
            ),
            t.checked_mul(a)
                .map_or(Some("T × action_dim overflows".into()), |ta| {
                    expect(
                        "actions",
                        self.actions.len(),
                        &format!("T × A = {t} × {a}"),
                        Some(ta),
                    )
                }),
            if (h == 0) != (w == 0) {
                Some(format!("image_hw {:?} has one zero side", self.image_hw))
            } else {
                None
            },
            expect(
                "observations",
                self.observations.len(),
                &format!("T × H × W × 3 = {t} × {h} × {w} × 3"),
                t.checked_mul(frame),
            ),
            expect(
                "initial_observation",
                self.initial_observation.len(),
                &format!("0 or H × W × 3 = {frame}"),
                either(0, frame)(self.initial_observation.len()),
            ),
            expect(
                "keypoints",
                self.keypoints.len(),
                &format!("T × K = {t} × {k}"),
                t.checked_mul(k),
            ),
            expect(
                "initial_keypoints",
                self.initial_keypoints.len(),
                &format!("0 or K = {k}"),
                either(0, k)(self.initial_keypoints.len()),
            ),
            expect(
                "performance",
                self.performance.len(),
                &format!("0 or T = {t}"),
                either(0, t)(self.performance.len()),
            ),
            expect(
                "normalized_performance",
                self.normalized_performance.len(),
                &format!("0 or T = {t}"),
                either(0, t)(self.normalized_performance.len()),
            ),
            expect(
                "particles",
                self.particles.len(),
                &format!("(T + 1) × N × 3 = {} × {n} × 3", t + 1),
                (t + 1).checked_mul(n).and_then(|tn| tn.checked_mul(3)),
            ),
            expect(
                "held",
                self.held.len(),
                &format!("T × {PICKERS} = {t} × {PICKERS}, or 0 without particles"),
                Some(if n == 0 { 0 } else { t * PICKERS }),
            ),
            expect(
                "pickers",
                self.pickers.len(),
                &format!(
                    "(T + 1) × {PICKERS} × 3 = {} × {PICKERS} × 3, or 0 without particles",
                    t + 1
                ),
                Some(if n == 0 { 0 } else { (t + 1) * PICKERS * 3 }),
            ),
            self.held
                .iter()
                .find(|&&h| h < -1 || (h >= 0 && h as usize >= n))
                .map(|h| format!("held names particle {h} of a cloth of {n}")),
        ];
        checks.into_iter().flatten().next()
    }
}

/// Row `t` of a row-major array with rows of `width` elements; None when out of range or
/// `width` is 0.
fn row<T>(data: &[T], width: usize, t: usize) -> Option<&[T]> {
    if width == 0 {
        return None;
    }
    let start = t.checked_mul(width)?;
    data.get(start..start.checked_add(width)?)
}

/// Helpers shared by the unit tests.
#[cfg(test)]
pub(crate) mod testutil {
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use crate::Rollout;

    /// A rollout of `t` steps with every field filled from `seed`: floats are arbitrary bit
    /// patterns (NaNs, infinities, subnormals, -0.0 included) so that a round trip is tested
    /// bit for bit.
    pub fn random_rollout(seed: u64, t: usize, hw: [usize; 2], a: usize, k: usize) -> Rollout {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let frame = hw[0] * hw[1] * 3;
        let mut bytes = |n: usize| (0..n).map(|_| rng.random::<u8>()).collect::<Vec<_>>();
        let observations = bytes(t * frame);
        let initial_observation = bytes(frame);
        let mut floats = |n: usize| {
            (0..n)
                .map(|_| f32::from_bits(rng.random::<u32>()))
                .collect::<Vec<_>>()
        };
        let actions = floats(t * a);
        let rewards = floats(t);
        let keypoints = floats(t * k);
        let initial_keypoints = floats(k);
        let performance = floats(t);
        let normalized_performance = floats(t);
        let num_particles = 4;
        let particles = floats((t + 1) * num_particles * 3);
        let pickers = floats((t + 1) * crate::PICKERS * 3);
        let terminals = (0..t).map(|_| rng.random::<bool>()).collect();
        let held = (0..t * crate::PICKERS)
            .map(|_| rng.random_range(-1..num_particles as i32))
            .collect();
        Rollout {
            observations,
            image_hw: hw,
            initial_observation,
            actions,
            action_dim: a,
            rewards,
            terminals,
            keypoints,
            initial_keypoints,
            keypoint_dim: k,
            performance,
            normalized_performance,
            particles,
            num_particles,
            held,
            pickers,
        }
    }

    /// Asserts that two rollouts are equal, comparing floats by their bits.
    pub fn assert_bit_identical(a: &Rollout, b: &Rollout) {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(a.observations, b.observations, "observations");
        assert_eq!(a.image_hw, b.image_hw, "image_hw");
        assert_eq!(
            a.initial_observation, b.initial_observation,
            "initial_observation"
        );
        assert_eq!(bits(&a.actions), bits(&b.actions), "actions");
        assert_eq!(a.action_dim, b.action_dim, "action_dim");
        assert_eq!(bits(&a.rewards), bits(&b.rewards), "rewards");
        assert_eq!(a.terminals, b.terminals, "terminals");
        assert_eq!(bits(&a.keypoints), bits(&b.keypoints), "keypoints");
        assert_eq!(
            bits(&a.initial_keypoints),
            bits(&b.initial_keypoints),
            "initial_keypoints"
        );
        assert_eq!(a.keypoint_dim, b.keypoint_dim, "keypoint_dim");
        assert_eq!(bits(&a.performance), bits(&b.performance), "performance");
        let (na, nb) = (&a.normalized_performance, &b.normalized_performance);
        assert_eq!(bits(na), bits(nb), "normalized_performance");
        assert_eq!(bits(&a.particles), bits(&b.particles), "particles");
        assert_eq!(a.num_particles, b.num_particles, "num_particles");
        assert_eq!(a.held, b.held, "held");
        assert_eq!(bits(&a.pickers), bits(&b.pickers), "pickers");
    }
}

#[cfg(test)]
mod tests {
    use super::testutil::random_rollout;

    #[test]
    fn random_rollout_is_consistent_and_accessors_index_rows() {
        let r = random_rollout(1, 5, [2, 3], 8, 6);
        assert_eq!(r.layout_problem(), None);
        assert_eq!(r.particles_at(0), Some(&r.particles[..12]));
        assert_eq!(
            r.particles_at(5),
            Some(&r.particles[60..72]),
            "after the last step"
        );
        assert_eq!(r.particles_at(6), None);
        assert_eq!(r.held_at(4), Some(&r.held[8..10]));
        assert_eq!(r.held_at(5), None);
        assert_eq!(r.pickers_at(5), Some(&r.pickers[30..36]));
        let mut bad = r.clone();
        bad.pickers.clear();
        assert!(bad.layout_problem().unwrap().contains("pickers"));
        let mut bad = r.clone();
        bad.held[3] = 4;
        assert!(
            bad.layout_problem()
                .unwrap()
                .contains("particle 4 of a cloth of 4")
        );
        bad.held.pop();
        assert!(bad.layout_problem().unwrap().contains("held"));
        let mut bad = r.clone();
        bad.particles.truncate(5 * 12);
        assert!(bad.layout_problem().unwrap().contains("particles"));
        assert_eq!(r.observation(4), Some(&r.observations[4 * 18..5 * 18]));
        assert_eq!(r.observation(5), None);
        assert_eq!(r.action(1).map(<[f32]>::len), Some(8));
        assert_eq!(r.action(5), None);
        assert_eq!(
            r.keypoints_at(2).map(|k| k[0].to_bits()),
            Some(r.keypoints[12].to_bits())
        );
    }

    #[test]
    fn layout_problems_are_found() {
        let good = random_rollout(2, 4, [2, 2], 8, 3);
        let mut cases = Vec::new();
        let mut r = good.clone();
        r.terminals.pop();
        cases.push((r, "terminals"));
        let mut r = good.clone();
        r.actions.push(0.0);
        cases.push((r, "actions"));
        let mut r = good.clone();
        r.image_hw = [2, 3];
        cases.push((r, "observations"));
        let mut r = good.clone();
        r.image_hw = [0, 2];
        cases.push((r, "image_hw"));
        let mut r = good.clone();
        r.initial_keypoints.pop();
        cases.push((r, "initial_keypoints"));
        let mut r = good.clone();
        r.performance.push(1.0);
        cases.push((r, "performance"));
        for (rollout, field) in cases {
            let problem = rollout
                .layout_problem()
                .expect("inconsistent rollout is caught");
            assert!(problem.contains(field), "{problem:?} should name {field}");
        }
        let mut no_images = good;
        no_images.image_hw = [0, 0];
        no_images.observations.clear();
        no_images.initial_observation.clear();
        assert_eq!(no_images.layout_problem(), None);
    }
}
