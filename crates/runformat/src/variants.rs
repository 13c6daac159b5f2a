//! The variants, by id: the study's seven, then four that go beyond it by using M as a
//! model rather than a feature (C trained inside M's dream; planning with M); what each
//! controller sees and remembers, how it is trained, and how the report shows it (label,
//! group, colour).

use serde::{Deserialize, Serialize};

/// What the controller sees as its state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateKind {
    /// The 78-float keypoint vector, standardised.
    Keypoints,
    /// The VAE's latent mean of the 64 × 64 RGB observation.
    Vae,
    /// Raw 64 × 64 pixels (the CNN controller).
    Pixels,
}

/// The memory the controller gets alongside its state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MemoryKind {
    /// An MDN-RNN trained on the collected rollouts.
    Trained,
    /// The same network kept at its (seeded) random initialisation.
    Untrained,
    /// No memory: the controller sees the state alone.
    None,
}

/// How the variant is trained.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Procedure {
    /// Collect, train V and M, run CMA-ES in the real env, retrain on the new rollouts.
    Iterative,
    /// V (if any) trained once on the random rollouts, then CMA-ES loops only.
    OneShot,
    /// Ha & Schmidhuber's Doom agent: C trained by CMA-ES inside M ("the dream", `[dream]`);
    /// the real env only collects data with the dream's best C (M is retrained on it) and
    /// evaluates.
    Dream,
    /// Model-predictive control: CEM over action sequences (`[policy.cem]`) scored by
    /// rolling M forward, replanning every step; its real episodes are M's data (`[plan]`).
    Plan,
}

impl Procedure {
    /// True when V and M are retrained on each iteration's rollouts.
    pub fn retrains(self) -> bool {
        !matches!(self, Self::OneShot)
    }
}

/// One row of the study's table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    /// The id used on the command line and in run directories.
    pub id: &'static str,
    /// The state the controller sees.
    pub state: StateKind,
    /// Its memory.
    pub memory: MemoryKind,
    /// How it is trained.
    pub procedure: Procedure,
    /// A one-line description for help texts and reports.
    pub description: &'static str,
    /// A short name for legends and tables.
    pub label: &'static str,
    /// The variant's colour in every figure, as RGB bytes.
    pub rgb: (u8, u8, u8),
}

impl Variant {
    /// Keypoint or RGB: which observation the controller is built on.
    pub fn group(&self) -> Group {
        match self.state {
            StateKind::Keypoints => Group::Keypoint,
            StateKind::Vae | StateKind::Pixels => Group::Rgb,
        }
    }
}

/// Which observation a variant's controller is built on; the report compares variants within
/// a group.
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

/// How many of [`VARIANTS`] are the study's own (the first ones).
pub const STUDY_VARIANTS: usize = 7;

/// Every variant: the study's seven in the study's order, then those beyond it. Colours:
/// keypoint variants in blues/greens, RGB variants in oranges/reds/purples; "with trained
/// MDN-RNN" is the darkest shade of each family; the variants beyond the study in pinks,
/// olives and greys.
pub const VARIANTS: [Variant; 11] = [
    Variant {
        id: "kp-wm",
        state: StateKind::Keypoints,
        memory: MemoryKind::Trained,
        procedure: Procedure::Iterative,
        description: "keypoints + trained MDN-RNN, iterative",
        label: "keypoints + MDN-RNN",
        rgb: (31, 119, 180),
    },
    Variant {
        id: "rgb-wm",
        state: StateKind::Vae,
        memory: MemoryKind::Trained,
        procedure: Procedure::Iterative,
        description: "VAE latent + trained MDN-RNN, iterative",
        label: "VAE + MDN-RNN",
        rgb: (214, 39, 40),
    },
    Variant {
        id: "kp-rnn-untrained",
        state: StateKind::Keypoints,
        memory: MemoryKind::Untrained,
        procedure: Procedure::Iterative,
        description: "keypoints + untrained RNN, iterative",
        label: "keypoints + untrained RNN",
        rgb: (23, 190, 207),
    },
    Variant {
        id: "rgb-rnn-untrained",
        state: StateKind::Vae,
        memory: MemoryKind::Untrained,
        procedure: Procedure::Iterative,
        description: "VAE latent + untrained RNN, iterative",
        label: "VAE + untrained RNN",
        rgb: (255, 127, 14),
    },
    Variant {
        id: "kp-only",
        state: StateKind::Keypoints,
        memory: MemoryKind::None,
        procedure: Procedure::OneShot,
        description: "controller on the keypoint vector alone",
        label: "keypoints only",
        rgb: (44, 160, 44),
    },
    Variant {
        id: "vae-only",
        state: StateKind::Vae,
        memory: MemoryKind::None,
        procedure: Procedure::OneShot,
        description: "controller on the VAE latent (VAE trained once)",
        label: "VAE only",
        rgb: (148, 103, 189),
    },
    Variant {
        id: "cnn",
        state: StateKind::Pixels,
        memory: MemoryKind::None,
        procedure: Procedure::OneShot,
        description: "CNN controller on raw pixels",
        label: "CNN on pixels",
        rgb: (140, 86, 75),
    },
    Variant {
        id: "kp-dream",
        state: StateKind::Keypoints,
        memory: MemoryKind::Trained,
        procedure: Procedure::Dream,
        description: "keypoints: C trained inside the MDN-RNN's dream, iterative",
        label: "keypoints, dream-trained",
        rgb: (227, 119, 194),
    },
    Variant {
        id: "rgb-dream",
        state: StateKind::Vae,
        memory: MemoryKind::Trained,
        procedure: Procedure::Dream,
        description: "VAE latent: C trained inside the MDN-RNN's dream, iterative",
        label: "VAE, dream-trained",
        rgb: (188, 189, 34),
    },
    Variant {
        id: "kp-plan",
        state: StateKind::Keypoints,
        memory: MemoryKind::Trained,
        procedure: Procedure::Plan,
        description: "keypoints: CEM planning in the MDN-RNN, replanning every step, iterative",
        label: "keypoints, CEM in M",
        rgb: (127, 127, 127),
    },
    Variant {
        id: "rgb-plan",
        state: StateKind::Vae,
        memory: MemoryKind::Trained,
        procedure: Procedure::Plan,
        description: "VAE latent: CEM planning in the MDN-RNN, replanning every step, iterative",
        label: "VAE, CEM in M",
        rgb: (255, 152, 150),
    },
];

/// Errors naming variants.
#[derive(Debug, thiserror::Error)]
#[error("unknown variant `{id}`; the variants are: {}", VARIANTS.map(|v| v.id).join(", "))]
pub struct UnknownVariant {
    /// The id asked for.
    pub id: String,
}

/// The variant with this id.
pub fn variant(id: &str) -> Result<Variant, UnknownVariant> {
    VARIANTS
        .iter()
        .copied()
        .find(|v| v.id == id)
        .ok_or_else(|| UnknownVariant { id: id.to_string() })
}

/// The variant with this id, if it is one.
pub fn by_id(id: &str) -> Option<&'static Variant> {
    VARIANTS.iter().find(|v| v.id == id)
}

/// Position of a variant in the study's order (unknown ids sort last).
pub fn order(id: &str) -> usize {
    VARIANTS
        .iter()
        .position(|v| v.id == id)
        .unwrap_or(VARIANTS.len())
}

/// Parses a comma-separated list of ids, keeping the study's order and dropping repeats;
/// `study` stands for the study's seven, `beyond` for the variants beyond it, `all` for
/// every one. Every id is checked before any is used.
pub fn parse_variants(list: &str) -> Result<Vec<Variant>, UnknownVariant> {
    let mut wanted: Vec<Variant> = Vec::new();
    for id in list.split(',').map(str::trim) {
        match id {
            "all" => wanted.extend(VARIANTS),
            "study" => wanted.extend(&VARIANTS[..STUDY_VARIANTS]),
            "beyond" => wanted.extend(&VARIANTS[STUDY_VARIANTS..]),
            id => wanted.push(variant(id)?),
        }
    }
    Ok(VARIANTS
        .iter()
        .copied()
        .filter(|v| wanted.contains(v))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lists_in_study_order() {
        let v = parse_variants("cnn, kp-wm,cnn").unwrap();
        assert_eq!(v.iter().map(|v| v.id).collect::<Vec<_>>(), ["kp-wm", "cnn"]);
        assert_eq!(parse_variants("all").unwrap().len(), 11);
        let study = parse_variants("study").unwrap();
        assert_eq!(study.len(), 7);
        assert!(
            study
                .iter()
                .all(|v| !matches!(v.procedure, Procedure::Dream | Procedure::Plan))
        );
        let ids =
            |l: &str| -> Vec<&str> { parse_variants(l).unwrap().iter().map(|v| v.id).collect() };
        assert_eq!(
            ids("beyond"),
            ["kp-dream", "rgb-dream", "kp-plan", "rgb-plan"]
        );
        assert_eq!(ids("kp-plan,kp-wm"), ["kp-wm", "kp-plan"]);
    }

    #[test]
    fn unknown_id_is_an_error_listing_the_ids() {
        let err = parse_variants("kp-wm,rgb-vm").unwrap_err().to_string();
        assert!(err.contains("rgb-vm") && err.contains("rgb-wm"), "{err}");
    }

    #[test]
    fn table_matches_the_study() {
        let iterative = VARIANTS
            .iter()
            .filter(|v| v.procedure == Procedure::Iterative);
        assert_eq!(iterative.count(), 4);
        assert_eq!(variant("cnn").unwrap().state, StateKind::Pixels);
        assert_eq!(
            variant("rgb-rnn-untrained").unwrap().memory,
            MemoryKind::Untrained
        );
    }

    #[test]
    fn ids_and_colours_are_unique_and_groups_follow_the_state() {
        for (i, a) in VARIANTS.iter().enumerate() {
            for b in &VARIANTS[i + 1..] {
                assert_ne!(a.id, b.id);
                assert_ne!(a.rgb, b.rgb, "{} and {} share a colour", a.id, b.id);
            }
        }
        let kp: Vec<&str> = VARIANTS
            .iter()
            .filter(|v| v.group() == Group::Keypoint)
            .map(|v| v.id)
            .collect();
        assert_eq!(
            kp,
            [
                "kp-wm",
                "kp-rnn-untrained",
                "kp-only",
                "kp-dream",
                "kp-plan"
            ]
        );
        assert_eq!(order("cnn"), 6);
        assert_eq!(order("nope"), 11);
        assert_eq!(by_id("vae-only").map(|v| v.label), Some("VAE only"));
    }
}
