//! The seven variants of the study (SPEC §3) as the report knows them: id, label, group and a
//! fixed colour, so that a variant looks the same in every figure.

/// Which observation a variant's controller is built on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Group {
    /// Keypoints (the constructed, structured state).
    Keypoint,
    /// RGB pixels, through a VAE or a CNN.
    Rgb,
}

impl Group {
    /// Human-readable name of the group.
    pub fn label(self) -> &'static str {
        match self {
            Group::Keypoint => "keypoint",
            Group::Rgb => "RGB",
        }
    }

    /// Short identifier used in file names.
    pub fn slug(self) -> &'static str {
        match self {
            Group::Keypoint => "kp",
            Group::Rgb => "rgb",
        }
    }
}

/// What the report knows about one variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VariantInfo {
    /// The id used for directories and in metrics (`kp-wm`, ...).
    pub id: &'static str,
    /// A short description for legends and tables.
    pub label: &'static str,
    /// Keypoint or RGB.
    pub group: Group,
    /// The variant's colour in every figure, as RGB bytes.
    pub rgb: (u8, u8, u8),
}

/// The seven variants in SPEC order. Colours: keypoint variants in blues/greens, RGB variants
/// in oranges/reds/purples; "with trained MDN-RNN" is the darkest shade of each family.
pub const VARIANTS: [VariantInfo; 7] = [
    VariantInfo {
        id: "kp-wm",
        label: "keypoints + MDN-RNN",
        group: Group::Keypoint,
        rgb: (31, 119, 180),
    },
    VariantInfo {
        id: "rgb-wm",
        label: "VAE + MDN-RNN",
        group: Group::Rgb,
        rgb: (214, 39, 40),
    },
    VariantInfo {
        id: "kp-rnn-untrained",
        label: "keypoints + untrained RNN",
        group: Group::Keypoint,
        rgb: (23, 190, 207),
    },
    VariantInfo {
        id: "rgb-rnn-untrained",
        label: "VAE + untrained RNN",
        group: Group::Rgb,
        rgb: (255, 127, 14),
    },
    VariantInfo {
        id: "kp-only",
        label: "keypoints only",
        group: Group::Keypoint,
        rgb: (44, 160, 44),
    },
    VariantInfo {
        id: "vae-only",
        label: "VAE only",
        group: Group::Rgb,
        rgb: (148, 103, 189),
    },
    VariantInfo {
        id: "cnn",
        label: "CNN on pixels",
        group: Group::Rgb,
        rgb: (140, 86, 75),
    },
];

/// The variant with this id, if it is one of the seven.
pub fn variant_info(id: &str) -> Option<&'static VariantInfo> {
    VARIANTS.iter().find(|v| v.id == id)
}

/// Position of a variant in SPEC order (unknown ids sort last).
pub fn variant_order(id: &str) -> usize {
    VARIANTS
        .iter()
        .position(|v| v.id == id)
        .unwrap_or(VARIANTS.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_unique_groups_as_spec() {
        for (i, a) in VARIANTS.iter().enumerate() {
            for b in &VARIANTS[i + 1..] {
                assert_ne!(a.id, b.id);
                assert_ne!(a.rgb, b.rgb, "{} and {} share a colour", a.id, b.id);
            }
        }
        let kp: Vec<&str> = VARIANTS
            .iter()
            .filter(|v| v.group == Group::Keypoint)
            .map(|v| v.id)
            .collect();
        assert_eq!(kp, ["kp-wm", "kp-rnn-untrained", "kp-only"]);
        assert_eq!(variant_order("cnn"), 6);
        assert_eq!(variant_order("nope"), 7);
    }
}
