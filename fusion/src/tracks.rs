//! Obstacle tracks from the lidar's clusters (issue 14 item 3): each obstacle's centre,
//! velocity and radius with their uncertainty, and the views the guidance avoids.
//!
//! **Model.** SPEC §13's obstacles move at constant velocity and keep their radius, so a
//! track is a linear Kalman filter on (p, v) (global frame) with a small white acceleration
//! noise ([`ACCEL_NOISE_MPS2`], for robustness, not because obstacles accelerate), and a
//! constant radius estimated by a scalar filter. A measurement is a cluster's free-radius
//! circle fit ([`crate::circle_fit::fit_circle_free`]): its centre and radius with the fit's
//! covariance.
//!
//! **Association.** Each measurement goes to the track whose predicted centre is nearest in
//! Mahalanobis distance (position covariance plus the fit's) inside the χ²₂ gate of
//! [`GATE_CHI2`], each track taking at most one measurement a scan; an unclaimed measurement
//! starts a track (velocity 0 with σ `init_sigma_velocity_mps`) while there is room
//! ([`MAX_TRACKS`]).
//!
//! **Confirmation and loss.** A track is shown to the guidance from its
//! [`CONFIRM_HITS`]-th measurement on (clutter rarely makes a five-point cluster twice in
//! the same place); a track not measured for [`DROP_AFTER_S`] is dropped.
//!
//! **The views** ([`Tracks::views`]): every confirmed track predicted to the current tick,
//! with its radius widened by its uncertainty, R̂ + [`WIDEN_SIGMAS`] · √(σ_R² + λ_max(P_p)),
//! λ_max(P_p) the largest eigenvalue of the centre's covariance: the disc then holds the
//! true obstacle with high probability (three standard deviations of the centre along its
//! worst direction and of the radius, combined), so the guidance's margin
//! (`obstacle_margin_m`) is kept beyond the obstacle's uncertain edge.
//!
//! **Static until moving** (`estimation.obstacle_static_until_moving`, off by default): a
//! track starts with v = 0 and σ_v = `init_sigma_velocity_mps` (10 m/s in the shipped
//! files), so its first fixes, a few centimetres apart, give it a velocity of decimetres to
//! metres per second (a second track of a static obstacle, seen as two arcs by two agents,
//! had 1.5 m/s after two fixes), which the guidance then extrapolates over its look-ahead
//! (4 s: metres) though the obstacle stands still. With the key, the view's velocity is 0
//! until v̂ is significant against its own covariance P_v, v̂ᵀ P_v⁻¹ v̂ > [`MOVING_CHI2`]
//! (χ²₂ at 99 %: a static obstacle's track passes it one tick in a hundred); a moving
//! obstacle passes it once σ_v has fallen below about a third of its speed (within a few
//! scans for 1 m/s and more). The filter itself is unchanged; only the view is.
//!
//! Everything lives in vectors of fixed capacity: nothing allocates once built.

use crate::guidance::avoid::ObstacleView;
use lasso_core::Vec2;
use lasso_core::obstacle::TrackSnapshot;
use nalgebra::{Matrix2, Matrix4, Matrix4x2, Vector2, Vector4};

/// The most obstacle tracks kept.
pub const MAX_TRACKS: usize = 64;
/// White acceleration noise of a track's constant-velocity model, m/s².
pub const ACCEL_NOISE_MPS2: f64 = 0.05;
/// Association gate: χ²₂ at 99.9 %.
pub const GATE_CHI2: f64 = 13.82;
/// Measurements before a track is shown.
pub const CONFIRM_HITS: u32 = 3;
/// A track not measured for this long is dropped, s.
pub const DROP_AFTER_S: f64 = 3.0;
/// Standard deviations by which a view's radius is widened.
pub const WIDEN_SIGMAS: f64 = 3.0;
/// A track's velocity reaches its view, with `static_until_moving`, above this
/// v̂ᵀ P_v⁻¹ v̂ (χ²₂ at 99 %).
pub const MOVING_CHI2: f64 = 9.21;

/// One obstacle measurement: a cluster's circle, global frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleFix {
    /// Centre, m.
    pub centre: Vec2,
    /// Covariance of the centre, m².
    pub centre_cov: [[f64; 2]; 2],
    /// Radius, m.
    pub radius_m: f64,
    /// Variance of the radius, m².
    pub radius_var_m2: f64,
}

/// One track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    /// (p_x, p_y, v_x, v_y), m and m/s.
    x: Vector4<f64>,
    p: Matrix4<f64>,
    radius_m: f64,
    radius_var_m2: f64,
    hits: u32,
    unseen_s: f64,
    claimed: bool,
    /// 1-based, in the order tracks were started (for the recordings; no effect on the filter).
    id: u64,
}

impl Track {
    /// Centre, m.
    pub fn centre(&self) -> Vec2 {
        Vec2::new(self.x[0], self.x[1])
    }
    /// Velocity, m/s.
    pub fn velocity(&self) -> Vec2 {
        Vec2::new(self.x[2], self.x[3])
    }
    /// Radius, m.
    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }
    /// Standard deviations (centre x, centre y, v_x, v_y, radius).
    pub fn sigmas(&self) -> [f64; 5] {
        [
            self.p[(0, 0)].sqrt(),
            self.p[(1, 1)].sqrt(),
            self.p[(2, 2)].sqrt(),
            self.p[(3, 3)].sqrt(),
            self.radius_var_m2.sqrt(),
        ]
    }
    /// Measurements taken.
    pub fn hits(&self) -> u32 {
        self.hits
    }
    /// Shown to the guidance.
    pub fn confirmed(&self) -> bool {
        self.hits >= CONFIRM_HITS
    }

    /// The track as the recordings carry it ([`TrackSnapshot`]): its state, its
    /// uncertainty and the widened radius the guidance avoids.
    pub fn snapshot(&self) -> TrackSnapshot {
        let s = self.sigmas();
        TrackSnapshot {
            id: self.id,
            confirmed: self.confirmed(),
            hits: self.hits,
            unseen_s: self.unseen_s,
            centre_m: [self.x[0], self.x[1]],
            velocity_mps: [self.x[2], self.x[3]],
            radius_m: self.radius_m,
            sigmas: s,
            view_radius_m: self.view(false).radius_m,
        }
    }

    /// Whether the velocity is significant: v̂ᵀ P_v⁻¹ v̂ > [`MOVING_CHI2`] (module docs).
    pub fn moving(&self) -> bool {
        let pv = self.p.fixed_view::<2, 2>(2, 2).into_owned();
        let v = Vector2::new(self.x[2], self.x[3]);
        pv.cholesky().is_some_and(|c| v.dot(&c.solve(&v)) > MOVING_CHI2)
    }

    fn view(&self, static_until_moving: bool) -> ObstacleView {
        let (a, b, d) = (self.p[(0, 0)], self.p[(0, 1)], self.p[(1, 1)]);
        let lambda_max = 0.5 * (a + d) + (0.25 * (a - d) * (a - d) + b * b).sqrt();
        ObstacleView {
            position: self.centre(),
            velocity: if static_until_moving && !self.moving() { Vec2::ZERO } else { self.velocity() },
            radius_m: self.radius_m + WIDEN_SIGMAS * (self.radius_var_m2 + lambda_max).sqrt(),
        }
    }
}

/// The tracks and their views.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracks {
    tracks: Vec<Track>,
    views: Vec<ObstacleView>,
    init_sigma_velocity_mps: f64,
    static_until_moving: bool,
    /// Tracks started.
    pub started: u64,
    /// Tracks dropped (unseen for [`DROP_AFTER_S`]).
    pub dropped: u64,
    /// Measurements that found no track and no room for one.
    pub overflow: u64,
}

impl Tracks {
    /// No tracks; a new track's velocity σ is `init_sigma_velocity_mps`.
    pub fn new(init_sigma_velocity_mps: f64) -> Tracks {
        Tracks {
            tracks: Vec::with_capacity(MAX_TRACKS),
            views: Vec::with_capacity(MAX_TRACKS),
            init_sigma_velocity_mps,
            static_until_moving: false,
            started: 0,
            dropped: 0,
            overflow: 0,
        }
    }

    /// Views static until the track's velocity is significant (module docs).
    pub fn static_until_moving(mut self, on: bool) -> Tracks {
        self.static_until_moving = on;
        self
    }

    /// Every track, confirmed or not.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// The confirmed tracks as the guidance sees them (module docs), at the last tick the
    /// tracks were predicted to or updated at.
    pub fn views(&self) -> &[ObstacleView] {
        &self.views
    }

    /// Propagates every track over `dt_s` and drops the lost ones.
    pub fn predict(&mut self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt_s;
        f[(1, 3)] = dt_s;
        let q = ACCEL_NOISE_MPS2 * ACCEL_NOISE_MPS2;
        let (t3, t2) = (dt_s.powi(3) / 3.0 * q, dt_s.powi(2) / 2.0 * q);
        let mut qm = Matrix4::zeros();
        for i in 0..2 {
            qm[(i, i)] = t3;
            qm[(i, i + 2)] = t2;
            qm[(i + 2, i)] = t2;
            qm[(i + 2, i + 2)] = dt_s * q;
        }
        for t in &mut self.tracks {
            t.x = f * t.x;
            t.p = f * t.p * f.transpose() + qm;
            t.unseen_s += dt_s;
        }
        let before = self.tracks.len();
        self.tracks.retain(|t| t.unseen_s <= DROP_AFTER_S);
        self.dropped += (before - self.tracks.len()) as u64;
        self.refresh_views();
    }

    /// Starts a scan's association: no track has a measurement yet.
    pub fn begin_scan(&mut self) {
        for t in &mut self.tracks {
            t.claimed = false;
        }
    }

    /// Takes one measurement (module docs). A non-finite or non-positive-definite one is
    /// refused (false).
    pub fn update(&mut self, z: &ObstacleFix) -> bool {
        let rz = Matrix2::new(z.centre_cov[0][0], z.centre_cov[0][1], z.centre_cov[1][0], z.centre_cov[1][1]);
        if !(z.centre.is_finite()
            && z.radius_m.is_finite()
            && z.radius_var_m2.is_finite()
            && z.radius_var_m2 > 0.0
            && rz.iter().all(|v| v.is_finite())
            && rz.cholesky().is_some())
        {
            return false;
        }
        let zv = Vector2::new(z.centre.x, z.centre.y);
        let mut best: Option<(usize, f64)> = None;
        for (i, t) in self.tracks.iter().enumerate() {
            if t.claimed {
                continue;
            }
            let s = t.p.fixed_view::<2, 2>(0, 0) + rz;
            let nu = zv - t.x.fixed_rows::<2>(0);
            let Some(ch) = s.cholesky() else { continue };
            let d2 = nu.dot(&ch.solve(&nu));
            if d2 <= GATE_CHI2 && best.is_none_or(|(_, b)| d2 < b) {
                best = Some((i, d2));
            }
        }
        match best {
            Some((i, _)) => {
                let t = &mut self.tracks[i];
                let s = t.p.fixed_view::<2, 2>(0, 0) + rz;
                let Some(s_inv) = s.cholesky().map(|c| c.inverse()) else { return false };
                let k: Matrix4x2<f64> = t.p.fixed_view::<4, 2>(0, 0) * s_inv;
                let nu = zv - t.x.fixed_rows::<2>(0);
                let mut i_kh = Matrix4::identity();
                i_kh.fixed_view_mut::<4, 2>(0, 0).copy_from(&(Matrix4x2::identity() - k));
                let p = i_kh * t.p * i_kh.transpose() + k * rz * k.transpose();
                let x = t.x + k * nu;
                let kr = t.radius_var_m2 / (t.radius_var_m2 + z.radius_var_m2);
                let radius = t.radius_m + kr * (z.radius_m - t.radius_m);
                if !(x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite()) && radius.is_finite())
                {
                    return false;
                }
                t.x = x;
                t.p = 0.5 * (p + p.transpose());
                t.radius_m = radius;
                t.radius_var_m2 *= 1.0 - kr;
                t.hits += 1;
                t.unseen_s = 0.0;
                t.claimed = true;
            }
            None if self.tracks.len() < MAX_TRACKS => {
                let sv = self.init_sigma_velocity_mps * self.init_sigma_velocity_mps;
                let mut p = Matrix4::zeros();
                p.fixed_view_mut::<2, 2>(0, 0).copy_from(&rz);
                p[(2, 2)] = sv;
                p[(3, 3)] = sv;
                self.tracks.push(Track {
                    x: Vector4::new(z.centre.x, z.centre.y, 0.0, 0.0),
                    p,
                    radius_m: z.radius_m,
                    radius_var_m2: z.radius_var_m2,
                    hits: 1,
                    unseen_s: 0.0,
                    claimed: true,
                    id: self.started + 1,
                });
                self.started += 1;
            }
            None => self.overflow += 1,
        }
        true
    }

    /// Rebuilds the views after a scan's updates.
    pub fn end_scan(&mut self) {
        self.refresh_views();
    }

    fn refresh_views(&mut self) {
        self.views.clear();
        let s = self.static_until_moving;
        self.views.extend(self.tracks.iter().filter(|t| t.confirmed()).map(|t| t.view(s)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix(x: f64, y: f64, r: f64) -> ObstacleFix {
        ObstacleFix {
            centre: Vec2::new(x, y),
            centre_cov: [[0.01, 0.0], [0.0, 0.01]],
            radius_m: r,
            radius_var_m2: 0.01,
        }
    }

    #[test]
    fn a_moving_obstacle_is_tracked_and_shown_from_its_third_fix_with_a_widened_radius() {
        let mut t = Tracks::new(10.0);
        let dt = 0.05;
        for k in 0..200 {
            if k > 0 {
                t.predict(dt);
            }
            t.begin_scan();
            let time = k as f64 * dt;
            assert!(t.update(&fix(50.0 + 2.0 * time, -3.0 * time, 3.0)));
            t.end_scan();
            assert_eq!(t.views().len(), usize::from(k + 1 >= CONFIRM_HITS as usize), "scan {k}");
        }
        let tr = &t.tracks()[0];
        let time = 199.0 * dt;
        assert!((tr.centre() - Vec2::new(50.0 + 2.0 * time, -3.0 * time)).norm() < 0.05, "{tr:?}");
        assert!((tr.velocity() - Vec2::new(2.0, -3.0)).norm() < 0.05, "{tr:?}");
        let v = t.views()[0];
        assert!(v.radius_m > 3.0 && v.radius_m < 3.3, "{v:?}");
        // The recordings' snapshot is the track and the view the guidance gets.
        let snap = tr.snapshot();
        assert_eq!((snap.id, snap.hits, snap.confirmed), (1, 200, true));
        assert_eq!(
            (snap.centre(), snap.radius_m, snap.view_radius_m),
            (v.position, tr.radius_m(), v.radius_m)
        );
        assert_eq!(
            (Vec2::new(snap.velocity_mps[0], snap.velocity_mps[1]), snap.sigmas),
            (v.velocity, tr.sigmas())
        );
        // Unseen, it coasts, its view widens, and it is dropped after DROP_AFTER_S.
        let r0 = v.radius_m;
        for _ in 0..10 {
            t.predict(dt);
        }
        assert!(t.views()[0].radius_m > r0);
        for _ in 0..((DROP_AFTER_S / dt) as usize) {
            t.predict(dt);
        }
        assert!(t.tracks().is_empty() && t.views().is_empty());
        assert_eq!(t.dropped, 1);
        // A far-away measurement starts a second track rather than joining the first.
        t.begin_scan();
        t.update(&fix(0.0, 0.0, 1.0));
        t.update(&fix(30.0, 0.0, 1.0));
        assert_eq!(t.tracks().len(), 2);
        assert_eq!(t.tracks().iter().map(|x| x.snapshot().id).collect::<Vec<_>>(), [2, 3]);
        assert!(!t.update(&ObstacleFix { radius_m: f64::NAN, ..fix(0.0, 0.0, 1.0) }));
    }

    #[test]
    fn static_until_moving_shows_a_static_obstacle_still_and_a_moving_one_moving() {
        let dt = 0.05;
        // A static obstacle whose first fixes scatter by a few centimetres (partial arcs).
        let jitter = [0.0, 0.04, -0.03, 0.05, -0.02, 0.03, -0.04, 0.02];
        let run = |on: bool, speed: f64| {
            let mut t = Tracks::new(10.0).static_until_moving(on);
            let mut shown = Vec::new();
            for (k, j) in jitter.iter().cycle().take(40).enumerate() {
                if k > 0 {
                    t.predict(dt);
                }
                t.begin_scan();
                let time = k as f64 * dt;
                assert!(t.update(&fix(20.0 + speed * time + j, 5.0 - j, 2.0)));
                t.end_scan();
                shown.push(t.views().first().map(|v| v.velocity));
            }
            (t, shown)
        };
        // Without the key the guidance is shown the filter's velocity, decimetres per second
        // at confirmation; with it, a still obstacle.
        let (off, shown_off) = run(false, 0.0);
        let first = shown_off[CONFIRM_HITS as usize - 1].unwrap();
        assert!(first.norm() > 0.1, "{first:?}");
        assert!(!off.tracks()[0].moving());
        let (_, shown_on) = run(true, 0.0);
        assert!(shown_on.iter().flatten().all(|v| *v == Vec2::ZERO), "{shown_on:?}");
        // An obstacle at 2 m/s is shown moving within a few scans of confirmation, and from
        // then on with the filter's velocity.
        let (moving, shown) = run(true, 2.0);
        let from = shown.iter().position(|v| v.is_some_and(|v| v != Vec2::ZERO)).unwrap();
        assert!(from <= CONFIRM_HITS as usize + 3, "shown moving only at scan {from}");
        let last = shown.last().unwrap().unwrap();
        assert!((last - Vec2::new(2.0, 0.0)).norm() < 0.3, "{last:?}");
        assert_eq!(last, moving.tracks()[0].velocity());
    }
}
