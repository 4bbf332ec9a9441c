//! Merging the agents' scans into one cloud relative to the virtual point X (SPEC §7, last
//! paragraph).
//!
//! Every lidar is aligned with the global axes, so a point relative to agent i becomes a
//! point relative to X by the translation p_i − X alone.

use lasso_core::Vec2;
use lasso_core::messages::LidarScan;

/// Clears `out` and appends, for each scan in the given order, every valid point plus
/// (agent_position − `x`): the merged cloud relative to X, m, global axes.
///
/// The caller passes the scans ordered by agent id, never by arrival (SPEC §12), so the
/// cloud — and everything fitted to it — is the same bits in one process or many. `out`
/// keeps its capacity, so a reused vector stops allocating after the first scans.
pub fn merge_into(scans: &[&LidarScan], x: Vec2, out: &mut Vec<Vec2>) {
    out.clear();
    out.reserve(scans.iter().map(|s| s.points().len()).sum());
    for scan in scans {
        let shift = Vec2::from(scan.agent_position_m) - x;
        out.extend(scan.points().iter().map(|p| Vec2::from(*p) + shift));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan_with(agent: [f64; 2], points: &[[f64; 2]]) -> LidarScan {
        let mut s = LidarScan { agent_position_m: agent, ..LidarScan::default() };
        s.points_m[..points.len()].copy_from_slice(points);
        s.n_points = points.len() as u32;
        s
    }

    #[test]
    fn merged_points_are_translated_to_x_in_the_given_scan_order() {
        let a = scan_with([10.0, 0.0], &[[1.0, 2.0], [3.0, 4.0]]);
        let b = scan_with([-5.0, 5.0], &[[0.5, -0.5]]);
        let x = Vec2::new(2.0, 1.0);
        let mut out = vec![Vec2::new(99.0, 99.0)]; // stale content is cleared
        merge_into(&[&a, &b], x, &mut out);
        let expected = [Vec2::new(9.0, 1.0), Vec2::new(11.0, 3.0), Vec2::new(-6.5, 3.5)];
        assert_eq!(out, expected);
        merge_into(&[&b, &a], x, &mut out);
        assert_eq!(out[0], Vec2::new(-6.5, 3.5));
        assert_eq!(out.len(), 3);
    }

    #[test]
    fn entries_beyond_n_points_and_empty_scans_contribute_nothing() {
        let mut a = scan_with([0.0, 0.0], &[[1.0, 1.0], [2.0, 2.0]]);
        a.n_points = 1;
        let empty = scan_with([7.0, 7.0], &[]);
        let mut out = Vec::new();
        merge_into(&[&empty, &a, &empty], Vec2::ZERO, &mut out);
        assert_eq!(out, [Vec2::new(1.0, 1.0)]);
        merge_into(&[], Vec2::ZERO, &mut out);
        assert!(out.is_empty());
    }
}
