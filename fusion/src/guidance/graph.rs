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
}
