//! The env's declared spaces (Gymnasium's `Box` and `Dict`): what an action may be and what
//! an observation holds in each [`ObservationMode`](crate::config::ObservationMode).

use crate::env::Observation;

/// A box of `f32` vectors: one lower and one upper bound per component.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxSpace {
    /// Lower bounds (may be −∞).
    pub low: Vec<f32>,
    /// Upper bounds (may be +∞).
    pub high: Vec<f32>,
}

impl BoxSpace {
    /// Number of components.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// True when `x` has [`BoxSpace::dim`] components, each within its bounds (so never a
    /// NaN).
    pub fn contains(&self, x: &[f32]) -> bool {
        x.len() == self.dim()
            && x.iter()
                .zip(self.low.iter().zip(&self.high))
                .all(|(v, (lo, hi))| lo <= v && v <= hi)
    }

    /// `x` clipped component-wise into the box, or `Err(index)` of the first component
    /// that is NaN or infinite (which no clipping places in the box). `x` must have
    /// [`BoxSpace::dim`] components.
    pub fn clip<const N: usize>(&self, x: &[f32; N]) -> Result<[f32; N], usize> {
        assert_eq!(N, self.dim(), "a vector of the box's dimension");
        if let Some(index) = x.iter().position(|v| !v.is_finite()) {
            return Err(index);
        }
        Ok(std::array::from_fn(|i| {
            x[i].clamp(self.low[i], self.high[i])
        }))
    }
}

/// An image space: `height × width × channels` bytes, each 0–255 (Gymnasium's `Box` of
/// `uint8`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageSpace {
    /// Rows, pixels.
    pub height: usize,
    /// Columns, pixels.
    pub width: usize,
    /// Channels per pixel (3: RGB).
    pub channels: usize,
}

impl ImageSpace {
    /// The shape `[height, width, channels]`.
    pub fn shape(&self) -> [usize; 3] {
        [self.height, self.width, self.channels]
    }

    /// True when `bytes` holds one image of this shape (every byte is in range).
    pub fn contains(&self, bytes: &[u8]) -> bool {
        bytes.len() == self.height * self.width * self.channels
    }
}

/// What an [`Observation`] holds, by observation mode.
#[derive(Clone, Debug, PartialEq)]
pub enum ObservationSpace {
    /// `keypoints` mode: the keypoint vector (unbounded positions, metres).
    Keypoints(BoxSpace),
    /// `rgb` mode: the camera image.
    Rgb(ImageSpace),
    /// `both` mode: a dict of the two (`keypoints`, `rgb`).
    Both {
        /// The keypoint vector.
        keypoints: BoxSpace,
        /// The camera image.
        rgb: ImageSpace,
    },
    /// `particles` mode: the keypoint vector and the cloth's particles (`N × 3` unbounded
    /// positions, the pickers' centres, and per picker the particle held in −1..N).
    Particles {
        /// The keypoint vector.
        keypoints: BoxSpace,
        /// Particles `N` of the cloth.
        particles: usize,
    },
}

impl ObservationSpace {
    /// The keypoint part, when the mode declares one.
    pub fn keypoints(&self) -> Option<&BoxSpace> {
        match self {
            Self::Keypoints(k)
            | Self::Both { keypoints: k, .. }
            | Self::Particles { keypoints: k, .. } => Some(k),
            Self::Rgb(_) => None,
        }
    }

    /// The image part, when the mode declares one.
    pub fn rgb(&self) -> Option<&ImageSpace> {
        match self {
            Self::Rgb(r) | Self::Both { rgb: r, .. } => Some(r),
            Self::Keypoints(_) | Self::Particles { .. } => None,
        }
    }

    /// Particles `N` of the cloth, when the mode declares them.
    pub fn particles(&self) -> Option<usize> {
        match self {
            Self::Particles { particles, .. } => Some(*particles),
            _ => None,
        }
    }

    /// True when `obs` holds every declared part, each in its space, and no image the mode
    /// does not declare.
    pub fn contains(&self, obs: &Observation) -> bool {
        let keypoints_ok = self.keypoints().is_none_or(|k| k.contains(&obs.keypoints));
        let rgb_ok = match (self.rgb(), &obs.rgb) {
            (Some(space), Some(bytes)) => space.contains(bytes),
            (None, None) => true,
            _ => false,
        };
        let particles_ok = match (self.particles(), &obs.particles) {
            (Some(n), Some(p)) => {
                p.positions.len() == 3 * n
                    && p.positions
                        .iter()
                        .chain(p.pickers.as_flattened())
                        .all(|v| v.is_finite())
                    && p.held.iter().all(|&h| h >= -1 && (h as i64) < n as i64)
            }
            (None, None) => true,
            _ => false,
        };
        keypoints_ok && rgb_ok && particles_ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box(n: usize) -> BoxSpace {
        BoxSpace {
            low: vec![-1.0; n],
            high: vec![1.0; n],
        }
    }

    #[test]
    fn a_box_holds_vectors_of_its_dimension_within_bounds() {
        let b = unit_box(3);
        assert!(b.contains(&[-1.0, 0.0, 1.0]));
        assert!(!b.contains(&[0.0, 0.0]), "too short");
        assert!(!b.contains(&[0.0, 1.5, 0.0]), "out of bounds");
        assert!(!b.contains(&[0.0, f32::NAN, 0.0]), "NaN");
        let unbounded = BoxSpace {
            low: vec![f32::NEG_INFINITY; 2],
            high: vec![f32::INFINITY; 2],
        };
        assert!(unbounded.contains(&[1e30, -1e30]));
        assert!(!unbounded.contains(&[f32::NAN, 0.0]));
    }

    #[test]
    fn clipping_puts_finite_values_in_the_box() {
        let b = unit_box(3);
        assert_eq!(b.clip(&[-3.0, 0.25, 7.0]), Ok([-1.0, 0.25, 1.0]));
        assert_eq!(b.clip(&[0.0, f32::NAN, f32::INFINITY]), Err(1));
        assert_eq!(b.clip(&[0.0, 2.0, f32::NEG_INFINITY]), Err(2));
    }

    #[test]
    fn observation_spaces_check_the_parts_their_mode_declares() {
        let image = ImageSpace {
            height: 2,
            width: 3,
            channels: 3,
        };
        let keypoints = unit_box(2);
        let obs = |rgb: Option<usize>| Observation {
            keypoints: vec![0.5, -0.5],
            rgb: rgb.map(|n| vec![7; n]),
            particles: None,
        };
        let both = ObservationSpace::Both {
            keypoints: keypoints.clone(),
            rgb: image,
        };
        assert!(both.contains(&obs(Some(18))));
        assert!(!both.contains(&obs(Some(17))), "wrong image size");
        assert!(!both.contains(&obs(None)), "image missing");
        let rgb = ObservationSpace::Rgb(image);
        assert!(rgb.contains(&obs(Some(18))));
        assert_eq!(rgb.keypoints(), None);
        let kp = ObservationSpace::Keypoints(keypoints);
        assert!(kp.contains(&obs(None)));
        assert!(
            !kp.contains(&obs(Some(18))),
            "an image the mode does not declare"
        );
        assert_eq!(image.shape(), [2, 3, 3]);
        let particles = ObservationSpace::Particles {
            keypoints: unit_box(2),
            particles: 2,
        };
        assert!(!particles.contains(&obs(None)), "particles missing");
        let with = |positions: Vec<f32>, held: [i32; 2]| Observation {
            particles: Some(crate::env::Particles {
                positions,
                pickers: [[0.0; 3]; 2],
                held,
            }),
            ..obs(None)
        };
        assert!(particles.contains(&with(vec![0.0; 6], [-1, 1])));
        assert!(
            !particles.contains(&with(vec![0.0; 6], [2, -1])),
            "no particle 2"
        );
        assert!(
            !particles.contains(&with(vec![0.0; 3], [-1, -1])),
            "one particle short"
        );
        assert!(
            !particles.contains(&with(vec![f32::NAN; 6], [-1, -1])),
            "NaN"
        );
        assert!(
            !kp.contains(&with(vec![0.0; 6], [-1, -1])),
            "particles kp does not declare"
        );
    }
}
