//! The cloth as a graph: one node per particle, directed mesh edges between neighbours of
//! the cloth grid with their rest lengths, found from the flat cloth a rollout starts from.

use crate::{Result, WmError};

/// The mesh edges of a cloth, each undirected edge stored once per direction.
#[derive(Clone, Debug, PartialEq)]
pub struct ClothGraph {
    /// Particles `N`.
    pub nodes: usize,
    /// Sender of each directed edge.
    pub senders: Vec<u32>,
    /// Receiver of each directed edge.
    pub receivers: Vec<u32>,
    /// Rest length of each directed edge, metres.
    pub rest: Vec<f32>,
}

impl ClothGraph {
    /// The graph of a cloth whose rest state is `positions` (`N × 3`, flat): every pair of
    /// particles closer than `reach` × the grid spacing (the distance from particle 0 to
    /// its nearest particle) is an edge. `reach` 1.5 joins the 8 neighbours of a grid
    /// particle: stretch and shear, as the simulator's constraints.
    pub fn from_rest(positions: &[f32], reach: f32) -> Result<Self> {
        let nodes = positions.len() / 3;
        if nodes < 2 || positions.len() != 3 * nodes {
            return Err(WmError::Data(format!(
                "a cloth graph needs at least 2 particles of 3 coordinates, got {} values",
                positions.len()
            )));
        }
        let at = |i: usize| [positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]];
        let spacing = (1..nodes)
            .map(|j| distance(positions, 0, j))
            .fold(f32::INFINITY, f32::min);
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(WmError::Data(
                "the rest state has coincident or non-finite particles".into(),
            ));
        }
        let limit = reach * spacing;
        // Bucket the particles in cells of `limit` on the floor plane.
        let cell = |p: [f32; 3]| ((p[0] / limit).floor() as i64, (p[2] / limit).floor() as i64);
        let mut buckets: std::collections::HashMap<(i64, i64), Vec<usize>> = Default::default();
        for i in 0..nodes {
            buckets.entry(cell(at(i))).or_default().push(i);
        }
        let (mut senders, mut receivers, mut rest) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..nodes {
            let (cx, cz) = cell(at(i));
            let mut near = Vec::new();
            for dx in -1..=1 {
                for dz in -1..=1 {
                    if let Some(b) = buckets.get(&(cx + dx, cz + dz)) {
                        near.extend(b.iter().copied().filter(|&j| j != i));
                    }
                }
            }
            near.sort_unstable();
            for j in near {
                let d = distance(positions, i, j);
                if d < limit {
                    senders.push(j as u32);
                    receivers.push(i as u32);
                    rest.push(d);
                }
            }
        }
        Ok(Self {
            nodes,
            senders,
            receivers,
            rest,
        })
    }

    /// Directed edges.
    pub fn edges(&self) -> usize {
        self.senders.len()
    }
}

/// `[nx, nz]` of a row-major cloth grid laid flat as `rest` (`N × 3`): a row ends where the
/// next particle is farther than 1.5 spacings from the last. None when the rows do not
/// tile the particles.
pub fn grid_of(rest: &[f32]) -> Option<[usize; 2]> {
    let n = rest.len() / 3;
    let gap = |i: usize| distance(rest, i - 1, i);
    if n < 2 {
        return None;
    }
    let spacing = gap(1);
    let nx = (2..n).find(|&i| gap(i) > 1.5 * spacing).unwrap_or(n);
    n.is_multiple_of(nx).then_some([nx, n / nx])
}

/// The distance between particles `i` and `j` of the `N × 3` `positions`.
fn distance(positions: &[f32], i: usize, j: usize) -> f32 {
    (0..3)
        .map(|k| (positions[3 * i + k] - positions[3 * j + k]).powi(2))
        .sum::<f32>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(nx: usize, nz: usize, s: f32) -> Vec<f32> {
        (0..nz)
            .flat_map(|r| (0..nx).flat_map(move |c| [c as f32 * s, 0.0, r as f32 * s]))
            .collect()
    }

    #[test]
    fn a_grid_has_its_stretch_and_shear_edges_both_ways() {
        let g = ClothGraph::from_rest(&grid(4, 3, 0.02), 1.5).unwrap();
        // Undirected: 3·3 + 4·2 stretch, 2·3·2 shear = 29; both ways 58.
        assert_eq!(g.edges(), 58);
        let corner = g.receivers.iter().filter(|&&r| r == 0).count();
        let inner = g.receivers.iter().filter(|&&r| r == 5).count();
        assert_eq!((corner, inner), (3, 8));
        for ((&s, &r), &l) in g.senders.iter().zip(&g.receivers).zip(&g.rest) {
            assert!(
                g.senders
                    .iter()
                    .zip(&g.receivers)
                    .any(|(&a, &b)| a == r && b == s)
            );
            assert!((l - 0.02).abs() < 1e-6 || (l - 0.02 * 2f32.sqrt()).abs() < 1e-6);
        }
        assert!(ClothGraph::from_rest(&[0.0; 6], 1.5).is_err(), "coincident");
        assert_eq!(grid_of(&grid(4, 3, 0.02)), Some([4, 3]));
        assert_eq!(grid_of(&grid(7, 1, 0.02)), Some([7, 1]));
    }
}
