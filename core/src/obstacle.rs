//! Obstacles (SPEC §13): discs of radius R_o whose centres move at constant velocity, and
//! the clearances the world's referee and the guidance measure against them.
//!
//! An obstacle's state is a function of time alone, p_o(t) = p_o(0) + v_o t, so every
//! process computes it from the scenario; no message carries it.

use crate::geometry::Vec2;

/// One obstacle: centre at t = 0, constant velocity, radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// Centre at t = 0, m.
    pub position_m: Vec2,
    /// Constant velocity, m/s.
    pub velocity_mps: Vec2,
    /// Radius R_o, m.
    pub radius_m: f64,
}

impl Obstacle {
    /// The centre at time `t_s`: p_o(0) + v_o t.
    pub fn centre_at(&self, t_s: f64) -> Vec2 {
        self.position_m + self.velocity_mps * t_s
    }

    /// The gap between the point `p` and the disc's edge at time `t_s`, m (negative inside).
    pub fn point_clearance_m(&self, p: Vec2, t_s: f64) -> f64 {
        (p - self.centre_at(t_s)).norm() - self.radius_m
    }

    /// The gap between the segment `a`–`b` (a chain link, which carries the rope) and the
    /// disc's edge at time `t_s`, m (negative where the segment crosses the disc).
    pub fn segment_clearance_m(&self, a: Vec2, b: Vec2, t_s: f64) -> f64 {
        segment_point_distance_m(a, b, self.centre_at(t_s)) - self.radius_m
    }
}

/// One of fusion's obstacle tracks at one tick, as the recordings and exports carry it
/// (issue 14 item 3; the filter is `lasso_fusion::tracks`). Not a wire message: only the
/// in-process engine sees fusion's tracks.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct TrackSnapshot {
    /// The track's number, 1-based, in the order tracks were started.
    pub id: u64,
    /// Shown to the guidance (measured often enough).
    pub confirmed: bool,
    /// Measurements taken.
    pub hits: u32,
    /// Time since the last measurement, s.
    pub unseen_s: f64,
    /// Estimated centre, m.
    pub centre_m: [f64; 2],
    /// Estimated velocity, m/s.
    pub velocity_mps: [f64; 2],
    /// Estimated radius R̂, m.
    pub radius_m: f64,
    /// Standard deviations: centre x, centre y (m), v_x, v_y (m/s), radius (m).
    pub sigmas: [f64; 5],
    /// The radius the guidance avoids: R̂ widened by the track's uncertainty, m (the
    /// guidance's margin `obstacle_margin_m` is kept beyond it).
    pub view_radius_m: f64,
}

impl TrackSnapshot {
    /// The centre as a vector.
    pub fn centre(&self) -> Vec2 {
        Vec2::new(self.centre_m[0], self.centre_m[1])
    }

    /// The track nearest obstacle `o` at `t_s` whose centre lies within the obstacle's disc
    /// (or 2 m of its centre, for a small one): the track of that obstacle, if any.
    pub fn of_obstacle<'a>(tracks: &'a [TrackSnapshot], o: &Obstacle, t_s: f64) -> Option<&'a TrackSnapshot> {
        let c = o.centre_at(t_s);
        let reach = o.radius_m.max(2.0);
        tracks
            .iter()
            .map(|t| ((t.centre() - c).norm(), t))
            .filter(|(d, _)| *d <= reach)
            .min_by(|a, b| a.0.total_cmp(&b.0).then(b.1.confirmed.cmp(&a.1.confirmed)))
            .map(|(_, t)| t)
    }
}

/// The distance from `p` to the segment `a`–`b`: to its nearest point, which is the foot of
/// the perpendicular when that lies inside the segment (SPEC §13: |(p − a) × e_ab|), else the
/// nearer end.
pub fn segment_point_distance_m(a: Vec2, b: Vec2, p: Vec2) -> f64 {
    let ab = b - a;
    let len_sq = ab.norm_sq();
    if len_sq == 0.0 {
        return (p - a).norm();
    }
    let s = ((p - a).dot(ab) / len_sq).clamp(0.0, 1.0);
    (p - (a + ab * s)).norm()
}

/// What is nearest an obstacle at one instant: an agent (1-based id) or the chain link
/// (i, i + 1) that starts at agent i.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Near {
    /// Agent i.
    Agent(usize),
    /// The chain link from agent i to agent i + 1.
    Link(usize),
}

/// The smallest clearance between the swarm (its agents and chain links, SPEC §5) and any
/// obstacle at time `t_s`: (clearance in m, what, obstacle's 1-based index). None without
/// obstacles. Agents are points: an agent collides when it is within R_o of the centre.
pub fn nearest(positions: &[Vec2], obstacles: &[Obstacle], t_s: f64) -> Option<(f64, Near, usize)> {
    let mut best: Option<(f64, Near, usize)> = None;
    let mut offer = |c: f64, what: Near, o: usize| {
        if best.is_none_or(|(b, _, _)| c < b) {
            best = Some((c, what, o));
        }
    };
    for (k, o) in obstacles.iter().enumerate() {
        for (i, &p) in positions.iter().enumerate() {
            offer(o.point_clearance_m(p, t_s), Near::Agent(i + 1), k + 1);
        }
        for (i, w) in positions.windows(2).enumerate() {
            offer(o.segment_clearance_m(w[0], w[1], t_s), Near::Link(i + 1), k + 1);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(x: f64, y: f64, r: f64) -> Obstacle {
        Obstacle { position_m: Vec2::new(x, y), velocity_mps: Vec2::ZERO, radius_m: r }
    }

    #[test]
    fn a_moving_obstacle_is_where_its_velocity_takes_it() {
        let o =
            Obstacle { position_m: Vec2::new(1.0, 2.0), velocity_mps: Vec2::new(-0.5, 3.0), radius_m: 1.0 };
        assert_eq!(o.centre_at(2.0), Vec2::new(0.0, 8.0));
        assert!((o.point_clearance_m(Vec2::new(0.0, 10.0), 2.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn segment_distance_is_the_perpendicular_inside_and_the_nearer_end_outside() {
        let (a, b) = (Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0));
        assert!((segment_point_distance_m(a, b, Vec2::new(4.0, 3.0)) - 3.0).abs() < 1e-12);
        assert!((segment_point_distance_m(a, b, Vec2::new(13.0, 4.0)) - 5.0).abs() < 1e-12);
        assert!((segment_point_distance_m(a, b, Vec2::new(-3.0, -4.0)) - 5.0).abs() < 1e-12);
        assert!((segment_point_distance_m(a, a, Vec2::new(3.0, 4.0)) - 5.0).abs() < 1e-12);
        // SPEC §13's cross-product form where the foot lies inside.
        let p = Vec2::new(7.0, -2.5);
        let e = (b - a) * (1.0 / (b - a).norm());
        assert!((segment_point_distance_m(a, b, p) - (p - a).cross(e).abs()).abs() < 1e-12);
    }

    #[test]
    fn a_link_between_two_clear_agents_can_still_cross_a_disc() {
        let agents = [Vec2::new(-5.0, 0.0), Vec2::new(5.0, 0.0), Vec2::new(5.0, 10.0)];
        let (c, what, o) = nearest(&agents, &[disc(30.0, 30.0, 1.0), disc(0.0, 0.5, 1.0)], 0.0).unwrap();
        assert_eq!((what, o), (Near::Link(1), 2));
        assert!((c - (-0.5)).abs() < 1e-12, "the link crosses the disc by 0.5 m, got {c}");
        assert_eq!(nearest(&agents, &[], 0.0), None);
    }
}
