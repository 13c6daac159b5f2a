//! SoftGym's ClothFold performance measure.

use glam::Vec3A;

/// The performance of a cloth state and its two terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Performance {
    /// `−fold_distance − drag_weight · drag_distance` (higher is better, 0 is perfect).
    pub total: f32,
    /// Mean distance between paired particles of halves A and B, metres.
    pub fold_distance_m: f32,
    /// Mean distance of half B's particles from where they started, metres.
    pub drag_distance_m: f32,
}

/// `performance = −mean‖p_A − p_B‖ − drag_weight · mean‖p_B − p_B(initial)‖` over the fold
/// pairs `(a, b)`.
pub fn performance(
    pos: &[Vec3A],
    initial: &[Vec3A],
    pairs: &[(usize, usize)],
    drag_weight: f32,
) -> Performance {
    if pairs.is_empty() {
        return Performance {
            total: 0.0,
            fold_distance_m: 0.0,
            drag_distance_m: 0.0,
        };
    }
    let (mut fold, mut drag) = (0.0f64, 0.0f64);
    for &(a, b) in pairs {
        fold += f64::from(pos[a].distance(pos[b]));
        drag += f64::from(pos[b].distance(initial[b]));
    }
    let n = pairs.len() as f64;
    let (fold, drag) = ((fold / n) as f32, (drag / n) as f32);
    Performance {
        total: -fold - drag_weight * drag,
        fold_distance_m: fold,
        drag_distance_m: drag,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_fold_scores_zero_and_flat_scores_minus_mean_width() {
        // Two particles 0.4 m apart; B stays put.
        let initial = [Vec3A::new(-0.2, 0.0, 0.0), Vec3A::new(0.2, 0.0, 0.0)];
        let flat = performance(&initial, &initial, &[(0, 1)], 1.2);
        assert!((flat.total + 0.4).abs() < 1e-6);
        let folded = [Vec3A::new(0.2, 0.0, 0.0), Vec3A::new(0.2, 0.0, 0.0)];
        assert_eq!(performance(&folded, &initial, &[(0, 1)], 1.2).total, 0.0);
    }

    #[test]
    fn dragging_b_is_penalised_with_its_weight() {
        let initial = [Vec3A::new(-0.2, 0.0, 0.0), Vec3A::new(0.2, 0.0, 0.0)];
        // Both moved together by 0.1 m: fold distance unchanged, drag 0.1.
        let moved = initial.map(|p| p + Vec3A::new(0.0, 0.0, 0.1));
        let perf = performance(&moved, &initial, &[(0, 1)], 1.2);
        assert!((perf.drag_distance_m - 0.1).abs() < 1e-6);
        assert!((perf.total - (-0.4 - 0.12)).abs() < 1e-6);
    }
}
