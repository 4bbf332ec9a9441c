//! Euclidean clustering of the merged cloud on a k-d tree (issue 14 item 3): two points are
//! in one cluster when a chain of points joins them whose every step is at most the
//! linking distance of the point it starts from.
//!
//! **Linking distance.** A point at range ρ from its own lidar has neighbours on the same
//! surface about ρΔ apart (Δ the azimuth step), more at grazing incidence. Point i links to
//! every point within ε_i = max([`MIN_LINK_M`], [`LINK_BEAMS`] · ρ_i Δ): three beam spacings,
//! so a surface seen head-on to about 70° of incidence stays one cluster, while two bodies
//! a few beam spacings apart in depth (an obstacle in front of the target) split.
//!
//! **Thinning.** Near contact a surface holds a point every few millimetres, so a ball of
//! radius ε holds hundreds. Walking the cloud in order (each scan's points in beam order),
//! a point within [`THIN`] · ε_i of the last representative joins it (a link of the ε-graph)
//! and is not queried; only representatives go into the tree, each queried with radius
//! max over its members of (ε_i + d_i) plus the largest d of any member to its representative
//! (d ≤ ε/4). So every pair of points within ε_i is linked, as in the plain ε-graph, and a
//! pair up to about 1.5 ε apart may be too: the clusters are those of a linking distance
//! between ε and 1.5 ε, which the margins above (three beam spacings) absorb.
//!
//! **The tree.** An implicit, balanced 2-d tree over an index array: the median along x,
//! then y, by `select_nth_unstable` (deterministic: the same cloud gives the same tree), down
//! to leaves of [`LEAF`] points; the radius query descends only into halves the ball
//! reaches. Built in place in buffers the clusterer keeps, so a scan allocates nothing once
//! they have grown. (Why not `kiddo`: its trees are built into storage of their own with no
//! way to rebuild into an existing one, so a tree per scan would allocate every scan; the
//! period must not allocate. Its queries can run on caller-owned scratch; its construction
//! cannot.)
//!
//! **Order.** Clusters are numbered by their lowest point index, and each cluster lists its
//! points in ascending index, so one cluster holding the whole cloud is the cloud itself, in
//! its order: the circle fit of that cluster sees exactly the points it saw before
//! clustering existed.

use lasso_core::Vec2;

/// The smallest linking distance, m.
pub const MIN_LINK_M: f64 = 0.5;
/// The linking distance in beam spacings at the point's range.
pub const LINK_BEAMS: f64 = 3.0;
/// A point within this fraction of its linking distance of the previous representative
/// joins it without a query of its own (module docs).
pub const THIN: f64 = 0.25;
/// Points per leaf of the tree.
const LEAF: usize = 8;

/// One cluster: a range of [`Clusters::members`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cluster {
    /// First entry in `members`.
    pub start: usize,
    /// Number of points.
    pub len: usize,
}

/// The clusterer's buffers and its last result.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Clusters {
    reps: Vec<u32>,
    reach: Vec<f64>,
    order: Vec<u32>,
    parent: Vec<u32>,
    label: Vec<u32>,
    counts: Vec<usize>,
    /// Point indices, cluster by cluster, ascending within each.
    pub members: Vec<u32>,
    /// The clusters, by their lowest point index.
    pub clusters: Vec<Cluster>,
}

impl Clusters {
    /// Empty buffers with room for `n` points.
    pub fn with_capacity(n: usize) -> Clusters {
        Clusters {
            reps: Vec::with_capacity(n),
            reach: Vec::with_capacity(n),
            order: Vec::with_capacity(n),
            parent: Vec::with_capacity(n),
            label: Vec::with_capacity(n),
            counts: Vec::with_capacity(n),
            members: Vec::with_capacity(n),
            clusters: Vec::with_capacity(n),
        }
    }

    /// The point indices of cluster `c`.
    pub fn of(&self, c: &Cluster) -> &[u32] {
        &self.members[c.start..c.start + c.len]
    }

    /// Clusters `points` (finite), point i linking within `link_m(i)` (module docs).
    pub fn run(&mut self, points: &[Vec2], link_m: impl Fn(usize) -> f64) {
        let n = points.len();
        self.parent.clear();
        self.parent.extend(0..n as u32);
        // Thinning: a point within a quarter of its linking distance of the last
        // representative joins it (a link of the ε-graph) and is not queried.
        self.reps.clear();
        self.reach.clear();
        let mut farthest_m = 0.0f64;
        for (i, &p) in points.iter().enumerate() {
            let eps = link_m(i);
            if let (Some(&r), Some(reach)) = (self.reps.last(), self.reach.last_mut()) {
                let d = (p - points[r as usize]).norm();
                if d <= THIN * eps {
                    union(&mut self.parent, r, i as u32);
                    // Any point within ε_i of i is within ε_i + d of r.
                    *reach = reach.max(eps + d);
                    farthest_m = farthest_m.max(d);
                    continue;
                }
            }
            self.reps.push(i as u32);
            self.reach.push(eps);
        }
        self.order.clear();
        self.order.extend_from_slice(&self.reps);
        build(points, &mut self.order, 0);
        // A representative's query reaches every representative that has a member within
        // the linking distance of one of its own: ε + d of it, plus the other's d.
        for (&r, &reach) in self.reps.iter().zip(&self.reach) {
            let radius = reach + farthest_m;
            let (order, parent) = (&self.order, &mut self.parent);
            query(points, order, 0, points[r as usize], radius * radius, &mut |j| union(parent, r, j));
        }
        // Number the clusters by their lowest index; list members in ascending index.
        self.label.clear();
        self.label.resize(n, u32::MAX);
        self.counts.clear();
        for i in 0..n {
            let r = find(&mut self.parent, i as u32) as usize;
            if self.label[r] == u32::MAX {
                self.label[r] = self.counts.len() as u32;
                self.counts.push(0);
            }
            let l = self.label[r];
            self.counts[l as usize] += 1;
            self.label[i] = l; // i ≥ r, so r's own label is already read
        }
        self.clusters.clear();
        let mut start = 0;
        for c in &mut self.counts {
            self.clusters.push(Cluster { start, len: *c });
            let len = *c;
            *c = start; // now the next free slot of the cluster
            start += len;
        }
        self.members.clear();
        self.members.resize(n, 0);
        for i in 0..n {
            let slot = &mut self.counts[self.label[i] as usize];
            self.members[*slot] = i as u32;
            *slot += 1;
        }
    }
}

fn coord(p: Vec2, axis: usize) -> f64 {
    if axis == 0 { p.x } else { p.y }
}

/// Arranges `idx` as an implicit tree: its middle entry splits the rest along `axis`.
fn build(points: &[Vec2], idx: &mut [u32], axis: usize) {
    if idx.len() <= LEAF {
        return;
    }
    let mid = idx.len() / 2;
    idx.select_nth_unstable_by(mid, |&a, &b| {
        coord(points[a as usize], axis).total_cmp(&coord(points[b as usize], axis))
    });
    let (left, right) = idx.split_at_mut(mid);
    build(points, left, 1 - axis);
    build(points, &mut right[1..], 1 - axis);
}

/// Calls `hit(j)` for every point j of the tree `idx` within √`r2` of `q`.
fn query(points: &[Vec2], idx: &[u32], axis: usize, q: Vec2, r2: f64, hit: &mut impl FnMut(u32)) {
    if idx.len() <= LEAF {
        for &j in idx {
            if (points[j as usize] - q).norm_sq() <= r2 {
                hit(j);
            }
        }
        return;
    }
    let mid = idx.len() / 2;
    let m = idx[mid];
    let p = points[m as usize];
    if (p - q).norm_sq() <= r2 {
        hit(m);
    }
    let delta = coord(q, axis) - coord(p, axis);
    if delta <= 0.0 || delta * delta <= r2 {
        query(points, &idx[..mid], 1 - axis, q, r2, hit);
    }
    if delta >= 0.0 || delta * delta <= r2 {
        query(points, &idx[mid + 1..], 1 - axis, q, r2, hit);
    }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize]; // path halving
        i = parent[i as usize];
    }
    i
}

/// Joins the sets of `a` and `b`, the lower root becoming the root.
fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle(c: Vec2, r: f64, n: usize, from: f64, to: f64) -> Vec<Vec2> {
        (0..n).map(|k| c + Vec2::from_angle(from + (to - from) * k as f64 / (n - 1) as f64) * r).collect()
    }

    #[test]
    fn the_tree_finds_exactly_the_brute_force_neighbours() {
        let pts: Vec<Vec2> = (0..500)
            .map(|k| Vec2::new(((k * 7919) % 1000) as f64 * 0.1, ((k * 104729) % 997) as f64 * 0.1))
            .collect();
        let mut idx: Vec<u32> = (0..pts.len() as u32).collect();
        build(&pts, &mut idx, 0);
        for q in [Vec2::new(50.0, 50.0), Vec2::new(0.0, 99.0), Vec2::new(33.3, 12.1)] {
            for r in [0.5, 3.0, 20.0] {
                let mut got = Vec::new();
                query(&pts, &idx, 0, q, r * r, &mut |j| got.push(j));
                got.sort_unstable();
                let want: Vec<u32> =
                    (0..pts.len() as u32).filter(|&j| (pts[j as usize] - q).norm_sq() <= r * r).collect();
                assert_eq!(got, want, "{q:?} {r}");
            }
        }
    }

    #[test]
    fn clustering_splits_a_target_and_an_obstacle_and_keeps_one_cluster_in_order() {
        // Target arc (R = 5) and, 4 m nearer X, an obstacle arc (R = 2); points 0.2 m apart.
        let mut pts = circle(Vec2::new(60.0, 0.0), 5.0, 40, 2.2, 4.1);
        let obstacle = circle(Vec2::new(50.0, 8.0), 2.0, 15, 2.0, 4.3);
        pts.extend(&obstacle);
        let mut c = Clusters::with_capacity(0);
        c.run(&pts, |_| 0.6);
        assert_eq!(c.clusters.len(), 2);
        assert_eq!(c.of(&c.clusters[0]), (0..40).collect::<Vec<u32>>().as_slice());
        assert_eq!(c.of(&c.clusters[1]), (40..55).collect::<Vec<u32>>().as_slice());
        // One body alone: one cluster, the cloud itself in its order.
        let one = &pts[..40];
        c.run(one, |_| 0.6);
        assert_eq!(c.clusters, [Cluster { start: 0, len: 40 }]);
        assert_eq!(c.members, (0..40).collect::<Vec<u32>>());
        // Interleaved input (two agents' scans of two bodies): clusters still by lowest index.
        let mixed: Vec<Vec2> = (0..15).flat_map(|k| [pts[k], obstacle[k]]).collect();
        c.run(&mixed, |_| 0.6);
        assert_eq!(c.clusters.len(), 2);
        assert!(c.of(&c.clusters[0]).iter().all(|&i| i % 2 == 0));
        c.run(&[], |_| 1.0);
        assert!(c.clusters.is_empty());
    }
}
