//! The rigid graph of the formation (SPEC §5, rigid-link rows).
//!
//! The thesis counts 2n − 1 equations, so the graph has 2n − 3 edges: the chain (i, i+1),
//! which carries the rope, plus the braces (i, i+2). A chain alone leaves the formation
//! floppy (it diverges). For n ≥ 4 the open end (1, n) is not an edge; for n = 3 the single
//! brace (1, 3) is the open end itself and it stays.

/// Edges as 0-based agent index pairs (i, j), i < j.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RigidGraph {
    /// Chain edges first (i, i+1), then braces (i, i+2).
    pub edges: Vec<(usize, usize)>,
    /// How many leading entries of `edges` are chain edges (n − 1).
    pub n_chain: usize,
}

impl RigidGraph {
    /// The chain-plus-braces graph on `n` agents in chain order.
    pub fn chain_with_braces(n: usize) -> RigidGraph {
        let mut edges: Vec<(usize, usize)> = (0..n.saturating_sub(1)).map(|i| (i, i + 1)).collect();
        let n_chain = edges.len();
        edges.extend((0..n.saturating_sub(2)).map(|i| (i, i + 2)));
        RigidGraph { edges, n_chain }
    }

    /// The graph of the gripping phase: without the braces (1, 3) and (n − 2, n) to the end
    /// agents (n ≥ 4). Extension of SPEC §5/§6: from t_grip on the end agents follow their
    /// grip law, which holds only the chain link to their neighbour, so those braces give way
    /// (SPEC §5 already switches their stabiliser off). Kept as rows, they still bind the
    /// inner agents' minimum-norm controls to a triangle the end agent no longer holds: when
    /// it swings flat (the end agent collinear with its two neighbours), the three rows of
    /// that triangle turn linearly dependent and the inner agents' controls grow without
    /// bound (σ_min/σ_max of the row-normalised A from 5e-3 to 2e-4 within 0.2 s in n6
    /// without agent 2).
    pub fn without_end_braces(&self) -> RigidGraph {
        let n = self.n_chain + 1;
        if n < 4 {
            return self.clone();
        }
        let edges = self.edges.iter().copied().filter(|&e| e != (0, 2) && e != (n - 3, n - 1)).collect();
        RigidGraph { edges, n_chain: self.n_chain }
    }

    /// The chain edges (i, i+1).
    pub fn chain(&self) -> &[(usize, usize)] {
        &self.edges[..self.n_chain]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn graph_has_two_n_minus_three_edges_for_every_n() {
        for n in 3..40 {
            let g = RigidGraph::chain_with_braces(n);
            assert_eq!(g.edges.len(), 2 * n - 3, "n = {n}");
            assert_eq!(g.chain().len(), n - 1);
            let has_open_end = g.edges.contains(&(0, n - 1));
            assert_eq!(has_open_end, n == 3, "open end is an edge only for n = 3 (n = {n})");
        }
    }

    #[test]
    fn the_gripping_graph_drops_only_the_two_end_braces() {
        for n in 4..20 {
            let g = RigidGraph::chain_with_braces(n);
            let grip = g.without_end_braces();
            assert_eq!(grip.edges.len(), 2 * n - 5, "n = {n}");
            assert_eq!(grip.chain(), g.chain());
            assert!(!grip.edges.contains(&(0, 2)) && !grip.edges.contains(&(n - 3, n - 1)));
            assert!(grip.edges.iter().all(|e| g.edges.contains(e)));
        }
        assert_eq!(RigidGraph::chain_with_braces(3).without_end_braces(), RigidGraph::chain_with_braces(3));
    }
}
