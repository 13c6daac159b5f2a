//! The seven variants of the study (SPEC §3), by id.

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
}

/// The study's seven variants, in the study's order.
pub const VARIANTS: [Variant; 7] = [
    Variant {
        id: "kp-wm",
        state: StateKind::Keypoints,
        memory: MemoryKind::Trained,
        procedure: Procedure::Iterative,
        description: "keypoints + trained MDN-RNN, iterative",
    },
    Variant {
        id: "rgb-wm",
        state: StateKind::Vae,
        memory: MemoryKind::Trained,
        procedure: Procedure::Iterative,
        description: "VAE latent + trained MDN-RNN, iterative",
    },
    Variant {
        id: "kp-rnn-untrained",
        state: StateKind::Keypoints,
        memory: MemoryKind::Untrained,
        procedure: Procedure::Iterative,
        description: "keypoints + untrained RNN, iterative",
    },
    Variant {
        id: "rgb-rnn-untrained",
        state: StateKind::Vae,
        memory: MemoryKind::Untrained,
        procedure: Procedure::Iterative,
        description: "VAE latent + untrained RNN, iterative",
    },
    Variant {
        id: "kp-only",
        state: StateKind::Keypoints,
        memory: MemoryKind::None,
        procedure: Procedure::OneShot,
        description: "controller on the keypoint vector alone",
    },
    Variant {
        id: "vae-only",
        state: StateKind::Vae,
        memory: MemoryKind::None,
        procedure: Procedure::OneShot,
        description: "controller on the VAE latent (VAE trained once)",
    },
    Variant {
        id: "cnn",
        state: StateKind::Pixels,
        memory: MemoryKind::None,
        procedure: Procedure::OneShot,
        description: "CNN controller on raw pixels",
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

/// Parses a comma-separated list of ids (`all` for every variant), keeping the study's order
/// and dropping repeats. Every id is checked before any is used.
pub fn parse_variants(list: &str) -> Result<Vec<Variant>, UnknownVariant> {
    if list.trim() == "all" {
        return Ok(VARIANTS.to_vec());
    }
    let wanted: Vec<Variant> = list
        .split(',')
        .map(|s| variant(s.trim()))
        .collect::<Result<_, _>>()?;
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
        assert_eq!(parse_variants("all").unwrap().len(), 7);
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
}
