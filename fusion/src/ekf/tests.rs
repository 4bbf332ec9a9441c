//! The EKF's unit and property tests (moved out of `ekf.rs`, issue 11; unchanged).

use super::*;
use proptest::prelude::*;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand_distr::{Distribution, StandardNormal};

fn from_m4(p: &Matrix4<f64>) -> [[f64; 4]; 4] {
    [0, 1, 2, 3].map(|i| [0, 1, 2, 3].map(|j| p[(i, j)]))
}

fn fix(r_m: f64, theta_rad: f64, sr: f64, st: f64) -> RangeBearing {
    RangeBearing { r_m, theta_rad, covariance: [[sr * sr, 0.0], [0.0, st * st]] }
}

/// The exact polar state of a relative position/velocity (SPEC §2).
fn polar(p: Vec2, v: Vec2) -> [f64; 4] {
    let s = RelativeState::between(Vec2::ZERO, Vec2::ZERO, p, v);
    [s.r_m, s.theta_rad, s.v_r_mps, s.v_theta_mps]
}

fn assert_spd_and_symmetric(ekf: &Ekf) {
    let p = ekf.covariance();
    let m = Matrix4::from_fn(|i, j| p[i][j]);
    assert_eq!(m, m.transpose(), "not exactly symmetric");
    assert!(m.symmetric_eigenvalues().iter().all(|&l| l > 0.0), "{m}");
}

fn known_strategy() -> impl Strategy<Value = Option<KnownTargetAccel>> {
    prop_oneof![
        Just(None),
        (-3.0..3.0f64, -3.2..3.2f64)
            .prop_map(|(a, b)| Some(KnownTargetAccel { accel_mps2: a, heading_rad: b })),
    ]
}

proptest! {
    #[test]
    fn the_jacobian_matches_a_central_finite_difference_of_the_dynamics(
        r in 1.0..300.0f64, theta in -3.2..3.2f64, vr in -30.0..30.0f64, vt in -30.0..30.0f64,
        ax in -5.0..5.0f64, ay in -5.0..5.0f64, known in known_strategy(),
    ) {
        let x = [r, theta, vr, vt];
        let a = Vec2::new(ax, ay);
        let f = jacobian(&x, a, known);
        for j in 0..4 {
            let h = 1e-6 * x[j].abs().max(1.0);
            let (mut xp, mut xm) = (x, x);
            xp[j] += h;
            xm[j] -= h;
            let (fp, fm) = (dynamics(&xp, a, known), dynamics(&xm, a, known));
            for i in 0..4 {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                prop_assert!((fd - f[i][j]).abs() <= 1e-6 * (1.0 + f[i][j].abs()),
                    "F[{}][{}] = {} vs {}", i, j, f[i][j], fd);
            }
        }
    }

    #[test]
    fn the_augmented_jacobian_matches_a_central_finite_difference_of_the_augmented_dynamics(
        r in 1.0..300.0f64, theta in -3.2..3.2f64, vr in -30.0..30.0f64, vt in -30.0..30.0f64,
        a_b in -2.0..2.0f64, ax in -5.0..5.0f64, ay in -5.0..5.0f64,
        vx in -12.0..12.0f64, vy in -12.0..12.0f64,
    ) {
        let x = [r, theta, vr, vt, a_b];
        let (a, v) = (Vec2::new(ax, ay), Some(Vec2::new(vx, vy)));
        // Away from a target at rest, where the direction of a_B is undefined.
        let (e_r, e_t) = los_frame(theta);
        prop_assume!((vx * e_r.x + vy * e_r.y + vr).hypot(vx * e_t.x + vy * e_t.y + vt) > 0.5);
        let f = jacobian_augmented(&x, a, v, None);
        for j in 0..5 {
            let h = 1e-6 * x[j].abs().max(1.0);
            let (mut xp, mut xm) = (x, x);
            xp[j] += h;
            xm[j] -= h;
            let (fp, fm) = (dynamics_augmented(&xp, a, v, None), dynamics_augmented(&xm, a, v, None));
            for i in 0..5 {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                prop_assert!((fd - f[i][j]).abs() <= 1e-5 * (1.0 + f[i][j].abs()),
                    "F[{}][{}] = {} vs {}", i, j, f[i][j], fd);
            }
        }
    }

    #[test]
    fn the_covariance_stays_symmetric_positive_definite_over_random_predicts_and_updates(
        ops in prop::collection::vec(
            (0.0..0.3f64, -3.0..3.0f64, -3.0..3.0f64, any::<bool>(), -4.0..1.0f64, any::<u64>()), 1..60),
        q in 0.0..2.0f64,
    ) {
        let cfg = EkfConfig { process_noise_mps2: q, max_substep_s: 0.02, target_accel_noise_mps3: None };
        let first = fix(120.0, 2.9, 0.1, 0.002);
        let mut ekf = Ekf::from_first_fix(&first, Vec2::new(4.2, 9.1), &InitSigmas::default(), cfg).unwrap();
        for (dt, ax, ay, do_update, log_sigma, seed) in ops {
            ekf.predict(dt, Vec2::new(ax, ay), None).unwrap();
            assert_spd_and_symmetric(&ekf);
            if do_update {
                let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
                let [r, th, _, _] = ekf.mean();
                let s = 10f64.powf(log_sigma);
                let n: f64 = StandardNormal.sample(&mut rng);
                let z = fix(r + s * n, th + s * 0.01 * n, s, s * 0.01);
                ekf.update(&z).unwrap();
                assert_spd_and_symmetric(&ekf);
            }
        }
        prop_assert!(ekf.sigmas().iter().all(|s| s.is_finite() && *s > 0.0));
    }
}

#[test]
fn with_zero_process_noise_the_prediction_follows_exactly_known_relative_motion() {
    let cfg = EkfConfig { process_noise_mps2: 0.0, max_substep_s: 0.01, target_accel_noise_mps3: None };
    let (p0, v0) = (Vec2::new(150.0, 150.0), Vec2::new(-9.2, -6.3));
    let a_x = Vec2::new(0.4, -0.7);
    let known = KnownTargetAccel { accel_mps2: 0.5, heading_rad: 2.0 };
    let a_b = Vec2::new(-known.heading_rad.sin(), known.heading_rad.cos()) * known.accel_mps2;
    let cases = [(Vec2::ZERO, None), (a_x, None), (a_x, Some(known))];
    for (a_x, known) in cases {
        let a_rel = known.map_or(Vec2::ZERO, |_| a_b) - a_x;
        let truth = |t: f64| polar(p0 + v0 * t + a_rel * (0.5 * t * t), v0 + a_rel * t);
        let x0 = truth(0.0);
        let p = Matrix4::identity();
        let mut one = Ekf::from_parts(x0, from_m4(&p), cfg).unwrap();
        let mut many = one.clone();
        one.predict(10.0, a_x, known).unwrap();
        for _ in 0..200 {
            many.predict(0.05, a_x, known).unwrap();
        }
        let want = truth(10.0);
        for ekf in [&one, &many] {
            let got = ekf.mean();
            assert!((got[0] - want[0]).abs() < 1e-6, "{got:?} vs {want:?}");
            assert!(wrap_angle(got[1] - want[1]).abs() < 1e-8, "{got:?} vs {want:?}");
            assert!((got[2] - want[2]).abs() < 1e-6 && (got[3] - want[3]).abs() < 1e-6);
        }
    }
}

#[test]
fn a_huge_measurement_covariance_barely_moves_the_mean() {
    let mut ekf = Ekf::from_first_fix(
        &fix(80.0, 0.3, 0.1, 0.01),
        Vec2::new(3.0, 1.0),
        &InitSigmas::default(),
        EkfConfig::default(),
    )
    .unwrap();
    let before = ekf.mean();
    let innovation = ekf.update(&fix(90.0, 0.5, 1e6, 1e4)).unwrap();
    let after = ekf.mean();
    assert!((innovation.residual[0] - 10.0).abs() < 1e-12);
    assert!(before.iter().zip(after).all(|(b, a)| (a - b).abs() < 1e-9), "{before:?} {after:?}");
    let tight = ekf.update(&fix(90.0, 0.5, 0.01, 0.001)).unwrap();
    assert!((ekf.mean()[0] - 90.0).abs() < 0.1, "a tight fix does move it: {tight:?}");
}

#[test]
fn a_bearing_just_across_the_seam_gives_a_small_innovation() {
    let eps = 1e-3;
    let x0 = [50.0, -std::f64::consts::PI + eps, -5.0, 1.0];
    let p = [[0.01, 0.0, 0.0, 0.0], [0.0, 1e-4, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let mut ekf = Ekf::from_parts(x0, p, EkfConfig::default()).unwrap();
    let innovation = ekf.update(&fix(50.0, std::f64::consts::PI - eps, 0.1, 0.01)).unwrap();
    assert!((innovation.residual[1] + 2.0 * eps).abs() < 1e-12, "{innovation:?}");
    assert!(innovation.nis < 1.0);
    let theta = ekf.mean()[1];
    assert!(theta.abs() > std::f64::consts::PI - 2.0 * eps && theta > -std::f64::consts::PI, "{theta}");
}

#[test]
fn bad_inputs_are_refused_and_leave_the_filter_unchanged() {
    let mut ekf = Ekf::from_first_fix(
        &fix(80.0, 0.3, 0.1, 0.01),
        Vec2::new(3.0, 1.0),
        &InitSigmas::default(),
        EkfConfig::default(),
    )
    .unwrap();
    let saved = ekf.clone();
    assert_eq!(ekf.predict(f64::NAN, Vec2::ZERO, None), Err(EkfError::NonFiniteInput));
    assert_eq!(ekf.predict(-0.1, Vec2::ZERO, None), Err(EkfError::BadInterval { dt_s: -0.1 }));
    assert_eq!(ekf.predict(1e5, Vec2::ZERO, None), Err(EkfError::BadInterval { dt_s: 1e5 }));
    assert_eq!(ekf.update(&fix(80.0, f64::INFINITY, 0.1, 0.01)), Err(EkfError::NonFiniteInput));
    let not_pd = RangeBearing { r_m: 80.0, theta_rad: 0.3, covariance: [[1.0, 2.0], [2.0, 1.0]] };
    assert_eq!(ekf.update(&not_pd), Err(EkfError::NotPositiveDefinite { which: "measurement" }));
    assert_eq!(ekf, saved);
    // Head-on into X (V_θ = 0): the range would go negative, which the polar model cannot
    // hold.
    let head_on = Vec2::from_angle(0.3) * 4.0;
    let mut ekf = Ekf::from_first_fix(
        &fix(80.0, 0.3, 0.1, 0.01),
        head_on,
        &InitSigmas::default(),
        EkfConfig::default(),
    )
    .unwrap();
    let saved = ekf.clone();
    assert!(matches!(ekf.predict(30.0, Vec2::ZERO, None), Err(EkfError::RangeNotPositive { .. })));
    assert_eq!(ekf, saved);
    let p = [[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let r = Ekf::from_parts([10.0, 0.0, 0.0, 0.0], p, EkfConfig::default());
    assert_eq!(r, Err(EkfError::NotPositiveDefinite { which: "state" }));
    assert!(ekf.nees([f64::NAN; 4]).is_err());
}

#[test]
fn the_first_fix_sets_the_velocity_of_a_target_at_rest() {
    let v_x = Vec2::new(4.2262, 9.0631);
    let ekf = Ekf::from_first_fix(
        &fix(205.66, 0.785, 0.1, 0.001),
        v_x,
        &InitSigmas::default(),
        EkfConfig::default(),
    )
    .unwrap();
    let want = polar(Vec2::from_angle(0.785) * 205.66, -v_x);
    let got = ekf.mean();
    assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-12), "{got:?} vs {want:?}");
    let s = ekf.sigmas();
    assert!((s[0] - 0.1).abs() < 1e-15 && (s[2] - 10.0).abs() < 1e-15);
}

#[test]
fn the_average_nees_over_sets_of_50_monte_carlo_runs_stays_in_the_chi_square_band() {
    // Synthetic problem, independent of the lidar: X at constant velocity, the target at
    // a constant velocity drawn from the prior the filter assumes (N(0, 5² I), i.e. "at
    // rest" with σ 5 m/s), polar fixes with known Gaussian noise at 20 Hz for 10 s.
    // With Q = 0 the filter's memory is unbounded, so one set of 50 runs gives per-step
    // averages that move together: whether most steps fall in the band is nearly one
    // coin toss per set. Ten independent sets of 50 make the check a statistic.
    let (sets, runs, steps, dt) = (10, 50, 200, 0.05);
    let (sr, st) = (0.1, 0.002);
    let v_x = Vec2::from_angle(65f64.to_radians()) * 10.0;
    let p0 = Vec2::new(150.0, 150.0);
    // One RK4 step per 50 ms: its error is far below the noise at r > 20 m.
    let cfg = EkfConfig { process_noise_mps2: 0.0, max_substep_s: dt, target_accel_noise_mps3: None };
    let init = InitSigmas { v_r_mps: 5.0, v_theta_mps: 5.0, ..InitSigmas::default() };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(2026);
    let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
    let (mut inside, mut grand) = (0, 0.0);
    for _ in 0..sets {
        let mut sum = vec![0.0; steps + 1];
        for _ in 0..runs {
            // Redraw a target that would pass within 20 m of X (the polar model's
            // singularity, which the cage keeps the target away from).
            let v_rel = loop {
                let v = Vec2::new(5.0 * n(), 5.0 * n()) - v_x;
                let t_min = (-p0.dot(v) / v.norm_sq()).clamp(0.0, steps as f64 * dt);
                if (p0 + v * t_min).norm() > 20.0 {
                    break v;
                }
            };
            let truth = |t: f64| polar(p0 + v_rel * t, v_rel);
            let mut measure = |x: [f64; 4]| fix(x[0] + sr * n(), x[1] + st * n(), sr, st);
            let mut ekf = Ekf::from_first_fix(&measure(truth(0.0)), v_x, &init, cfg).unwrap();
            sum[0] += ekf.nees(truth(0.0)).unwrap();
            for (k, s) in sum.iter_mut().enumerate().skip(1) {
                let t = k as f64 * dt;
                ekf.predict(dt, Vec2::ZERO, None).unwrap();
                ekf.update(&measure(truth(t))).unwrap();
                *s += ekf.nees(truth(t)).unwrap();
            }
        }
        // SPEC §9: the two-sided 95 % band of χ²(4N)/N for N = 50.
        inside += sum.iter().filter(|s| (3.25..=4.82).contains(&(**s / runs as f64))).count();
        grand += sum.iter().sum::<f64>() / (runs * (steps + 1)) as f64;
    }
    let (fraction, grand) = (inside as f64 / (sets * (steps + 1)) as f64, grand / sets as f64);
    assert!(fraction >= 0.8, "{:.0} % of (set, step) averages in band", 100.0 * fraction);
    // 500 runs: the grand mean's standard error is about √(8/500) ≈ 0.13.
    assert!((3.65..4.35).contains(&grand), "grand mean NEES {grand}");
}

/// A target on a circular arc (constant speed, constant a_B) relative to an observer at
/// the origin moving at `v_x`: its exact five-state truth at `t`.
fn turning_truth(p0: Vec2, speed: f64, beta0: f64, a_b: f64, v_x: Vec2, t: f64) -> [f64; 5] {
    let omega = a_b / speed;
    let (p, beta) = if omega.abs() < 1e-12 {
        (p0 + Vec2::from_angle(beta0) * (speed * t), beta0)
    } else {
        let rho = speed / omega;
        let b = beta0 + omega * t;
        (p0 + Vec2::new(b.sin() - beta0.sin(), beta0.cos() - b.cos()) * rho, b)
    };
    let [r, th, vr, vt] = polar(p - v_x * t, Vec2::from_angle(beta) * speed - v_x);
    [r, th, vr, vt, a_b]
}

fn augmented(q_j: f64) -> EkfConfig {
    EkfConfig { process_noise_mps2: 0.0, max_substep_s: 0.05, target_accel_noise_mps3: Some(q_j) }
}

#[test]
fn the_augmented_filter_learns_a_constant_target_acceleration_and_follows_the_turn() {
    let v_x = Vec2::new(4.2, 9.1);
    let (p0, speed, beta0, a_b) = (Vec2::new(150.0, 150.0), 5.0, std::f64::consts::PI, -0.7);
    let truth = |t: f64| turning_truth(p0, speed, beta0, a_b, v_x, t);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
    let (sr, st) = (0.01, 1e-4);
    let x0 = truth(0.0);
    let mut ekf = Ekf::from_first_fix(
        &fix(x0[0] + sr * n(), x0[1] + st * n(), sr, st),
        v_x,
        &InitSigmas::default(),
        augmented(0.0),
    )
    .unwrap();
    let blind = EkfConfig { target_accel_noise_mps3: None, ..augmented(0.0) };
    let mut four =
        Ekf::from_first_fix(&fix(x0[0], x0[1], sr, st), v_x, &InitSigmas::default(), blind).unwrap();
    assert_eq!(four.target_accel(), None);
    assert_eq!(ekf.predict(0.05, Vec2::ZERO, None), Err(EkfError::MissingObserverVelocity));
    for k in 1..=400 {
        let t = k as f64 * 0.05;
        ekf.predict_moving(0.05, Vec2::ZERO, Some(v_x), None).unwrap();
        four.predict(0.05, Vec2::ZERO, None).unwrap();
        let x = truth(t);
        let z = fix(x[0] + sr * n(), x[1] + st * n(), sr, st);
        ekf.update(&z).unwrap();
        four.update(&z).unwrap();
    }
    let (a_hat, sigma) = ekf.target_accel().unwrap();
    assert!((a_hat - a_b).abs() < 3.0 * sigma && sigma < 0.05, "â_B = {a_hat} ± {sigma}");
    // The four-state filter, blind to the turn, lags it: its NEES is far above χ²(4)'s.
    let t_end = truth(20.0);
    let truth4 = [t_end[0], t_end[1], t_end[2], t_end[3]];
    assert!(ekf.nees(truth4).unwrap() < 20.0, "augmented NEES {}", ekf.nees(truth4).unwrap());
    assert!(four.nees(truth4).unwrap() > 100.0, "four-state NEES {}", four.nees(truth4).unwrap());
}

#[test]
fn the_augmented_filter_is_consistent_on_turning_targets_over_sets_of_50_runs() {
    // Each run starts from the truth plus a draw from the initial covariance, so the
    // prior is exact; a_B ~ U(−1, 1), heading uniform, 5 m/s; polar fixes at 20 Hz, 10 s.
    let (sets, runs, steps, dt) = (6, 50, 200, 0.05);
    let (sr, st) = (0.05, 5e-4);
    let v_x = Vec2::from_angle(65f64.to_radians()) * 10.0;
    let p0_sigma = [sr, st, 1.0, 1.0, 0.3];
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(2027);
    let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
    let mut u = Xoshiro256PlusPlus::seed_from_u64(99);
    let (mut inside, mut grand) = (0, 0.0);
    for _ in 0..sets {
        let mut sum = vec![0.0; steps + 1];
        for _ in 0..runs {
            let a_b = rand_distr::Uniform::new(-1.0, 1.0).unwrap().sample(&mut u);
            let beta0 =
                rand_distr::Uniform::new(-std::f64::consts::PI, std::f64::consts::PI).unwrap().sample(&mut u);
            let truth = |t: f64| turning_truth(Vec2::new(150.0, 150.0), 5.0, beta0, a_b, v_x, t);
            let x0 = truth(0.0);
            let mean: [f64; 5] = std::array::from_fn(|i| x0[i] + p0_sigma[i] * n());
            let mut cov = [[0.0; 5]; 5];
            for i in 0..5 {
                cov[i][i] = p0_sigma[i] * p0_sigma[i];
            }
            let mut ekf = Ekf::from_parts_augmented(mean, cov, augmented(0.0)).unwrap();
            let four = |x: [f64; 5]| [x[0], x[1], x[2], x[3]];
            sum[0] += ekf.nees(four(x0)).unwrap();
            for (k, s) in sum.iter_mut().enumerate().skip(1) {
                let t = k as f64 * dt;
                ekf.predict_moving(dt, Vec2::ZERO, Some(v_x), None).unwrap();
                let x = truth(t);
                ekf.update(&fix(x[0] + sr * n(), x[1] + st * n(), sr, st)).unwrap();
                *s += ekf.nees(four(x)).unwrap();
            }
        }
        inside += sum.iter().filter(|s| (3.25..=4.82).contains(&(**s / runs as f64))).count();
        grand += sum.iter().sum::<f64>() / (runs * (steps + 1)) as f64;
    }
    let (fraction, grand) = (inside as f64 / (sets * (steps + 1)) as f64, grand / sets as f64);
    eprintln!("augmented: {:.1} % in band, grand mean NEES {grand:.3}", 100.0 * fraction);
    assert!(fraction >= 0.8, "{:.0} % of (set, step) averages in band", 100.0 * fraction);
    assert!((3.6..4.4).contains(&grand), "grand mean NEES {grand}");
}

#[test]
fn the_positive_definite_check_agrees_with_nalgebras_cholesky() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(12);
    let (mut yes, mut no) = (0, 0);
    for case in 0..4000 {
        // B Bᵀ + s I: positive definite for s > 0, often not for s < 0; some NaNs and zeros.
        let b = Matrix5::<f64>::from_fn(|_, _| StandardNormal.sample(&mut rng));
        let shift = f64::from(case % 9) - 6.0;
        let mut p: Matrix5<f64> = b * b.transpose() + Matrix5::identity() * shift;
        if case % 97 == 0 {
            p[(3, 3)] = f64::NAN;
        }
        if case % 89 == 0 {
            p = Matrix5::zeros();
        }
        let want = p.cholesky().is_some();
        assert_eq!(is_positive_definite(&p), want, "case {case}");
        if want { yes += 1 } else { no += 1 }
    }
    assert!(yes > 500 && no > 500, "{yes} {no}");
}

#[test]
fn the_stage_frame_from_the_substeps_bearing_is_within_a_few_ulp_of_los_frame() {
    let mut worst: f64 = 0.0;
    for k in 0..4000 {
        let theta0 = -7.0 + 0.0035 * f64::from(k);
        let model =
            Model { a_x: Vec2::ZERO, known: None, q: 0.0, estimated: None, base: (theta0, theta0.sin_cos()) };
        // Stage bearings a small step away (the series), and one far away (the fallback).
        for delta in [0.0, 1e-6, -3e-4, 0.02 * (0.37 * f64::from(k)).sin(), 0.049, 0.3] {
            let (e_r, e_t) = model.frame(theta0 + delta);
            let (w_r, w_t) = los_frame(theta0 + delta);
            let d = [e_r.x - w_r.x, e_r.y - w_r.y, e_t.x - w_t.x, e_t.y - w_t.y];
            worst = worst.max(d.iter().fold(0.0, |m, v| m.max(v.abs())));
        }
    }
    assert!(worst <= 6.7e-16, "{worst:e}");
}

#[test]
fn the_kept_frame_is_the_frame_of_the_committed_bearing() {
    // Every commit keeps sin_cos of the bearing it stores: after a first fix, predictions
    // over one and several substeps (the bearing wrapping past ±π) and updates, the frame
    // has the bits of los_frame(θ̂).
    let config = EkfConfig { target_accel_noise_mps3: Some(0.02), ..EkfConfig::default() };
    let z = fix(40.0, 3.1, 0.05, 0.002);
    let mut ekf = Ekf::from_first_fix(&z, Vec2::new(-2.0, 9.0), &InitSigmas::default(), config).unwrap();
    let bits = |(a, b): (Vec2, Vec2)| [a.x, a.y, b.x, b.y].map(f64::to_bits);
    for k in 0..200 {
        assert_eq!(bits(ekf.los_frame()), bits(los_frame(ekf.mean()[1])), "step {k}");
        let dt = if k % 7 == 0 { 0.035 } else { 0.01 };
        ekf.predict_moving(dt, Vec2::new(0.3, -0.2), Some(Vec2::new(-2.0, 9.0)), None).unwrap();
        if k % 5 == 0 {
            let m = ekf.mean();
            ekf.update(&fix(m[0] + 0.01, m[1] - 0.001, 0.05, 0.002)).unwrap();
        }
    }
    assert!(ekf.mean()[1] < 0.0, "the bearing wrapped past π: {:?}", ekf.mean());
}

/// The reference propagation: RK4 on (x, P) jointly in `n` equal substeps over `dt`, full
/// 5 × 5 matrices, Ṗ = FP + PFᵀ + GQGᵀ with the public model (`dynamics_augmented`,
/// `jacobian_augmented`), X's velocity `v_x + a_x τ` when a_B is estimated (σ_j² = `qj`).
fn reference_predict(
    (x0, p0): (Vector5<f64>, Matrix5<f64>),
    dt: f64,
    a_x: Vec2,
    v_x: Option<Vec2>,
    (q, qj): (f64, f64),
    n: usize,
) -> (Vector5<f64>, Matrix5<f64>) {
    let gqg = Matrix5::from_diagonal(&Vector5::new(0.0, 0.0, q, q, qj));
    let deriv = |tau: f64, x: &Vector5<f64>, p: &Matrix5<f64>| {
        let xs: [f64; 5] = (*x).into();
        let v = v_x.map(|v| v + a_x * tau);
        let f = Vector5::from(dynamics_augmented(&xs, a_x, v, None));
        let jac = jacobian_augmented(&xs, a_x, v, None);
        let jf = Matrix5::from_fn(|i, j| jac[i][j]);
        (f, jf * p + p * jf.transpose() + gqg)
    };
    let h = dt / n as f64;
    let (mut x, mut p) = (x0, p0);
    for k in 0..n {
        let t = k as f64 * h;
        let (k1x, k1p) = deriv(t, &x, &p);
        let (k2x, k2p) = deriv(t + h / 2.0, &(x + k1x * (h / 2.0)), &(p + k1p * (h / 2.0)));
        let (k3x, k3p) = deriv(t + h / 2.0, &(x + k2x * (h / 2.0)), &(p + k2p * (h / 2.0)));
        let (k4x, k4p) = deriv(t + h, &(x + k3x * h), &(p + k3p * h));
        x += (k1x + k2x * 2.0 + k3x * 2.0 + k4x) * (h / 6.0);
        p += (k1p + k2p * 2.0 + k3p * 2.0 + k4p) * (h / 6.0);
    }
    (x, p)
}

/// The largest |ΔP_ij| / √(S_ii S_jj) of `p` against the reference `want`: the difference
/// in the scale of `s` (a correlation's units when `s` is P).
fn scaled_difference(p: &[[f64; 5]; 5], want: &Matrix5<f64>, s: &Matrix5<f64>) -> f64 {
    let mut worst: f64 = 0.0;
    for i in 0..5 {
        for j in 0..5 {
            let scale = (s[(i, i)] * s[(j, j)]).sqrt();
            worst = worst.max((p[i][j] - want[(i, j)]).abs() / scale);
        }
    }
    worst
}

#[test]
fn the_covariance_prediction_is_second_order_against_a_fine_rk4_reference() {
    // Heun's method on P: local error C h³ (the README's "Throughput, seventh round" and
    // `heun_step`). So against a fine reference (100 RK4 substeps, whose own error is
    // (1/100)⁴ of RK4's, far below Heun's) one substep of h and one of h/2 differ from it by
    // a ratio near 2³ = 8 (Euler's local error gives 4, RK4's 32): the order, measured on
    // random states and covariances. P stays exactly symmetric, and the state (RK4) within
    // 1e-8 of the reference. Where Heun's P is not positive definite, `predict_moving` gives
    // RK4's.
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(77);
    let mut uniform = |lo: f64, hi: f64| rand_distr::Uniform::new(lo, hi).unwrap().sample(&mut rng);
    let (mut ratio_min, mut ratio_max, mut worst, mut fallbacks) = (f64::INFINITY, 0.0f64, 0.0f64, 0);
    for case in 0..300 {
        let estimate = case % 3 != 0;
        let x = Vector5::new(
            uniform(5.0, 150.0),
            uniform(-3.1, 3.1),
            uniform(-10.0, 10.0),
            uniform(-10.0, 10.0),
            if estimate { uniform(-1.0, 1.0) } else { 0.0 },
        );
        // P = S C S: standard deviations over several decades, a random correlation C.
        let sigmas = [
            10f64.powf(uniform(-3.0, 0.0)),
            10f64.powf(uniform(-5.0, -2.0)),
            10f64.powf(uniform(-2.0, 1.0)),
            10f64.powf(uniform(-2.0, 1.0)),
            if estimate { 10f64.powf(uniform(-2.0, 0.0)) } else { 1.0 },
        ];
        let b = Matrix5::<f64>::from_fn(|_, _| uniform(-1.0, 1.0));
        let mut c = b * b.transpose() + Matrix5::identity() * 0.2;
        if !estimate {
            for i in 0..4 {
                (c[(i, 4)], c[(4, i)]) = (0.0, 0.0);
            }
        }
        let d = Matrix5::from_fn(|i, j| if i == j { sigmas[i] / c[(i, i)].sqrt() } else { 0.0 });
        let p = symmetrise(&(d * c * d));
        let a_x = Vec2::new(uniform(-2.0, 2.0), uniform(-2.0, 2.0));
        let v_x = Vec2::new(uniform(-10.0, 10.0), uniform(-10.0, 10.0));
        let sigma_a = uniform(0.05, 1.0);
        let sigma_j = if estimate { Some(uniform(0.01, 0.5)) } else { None };
        let qj = sigma_j.map_or(0.0, |s| s * s);
        let cfg = |h: f64| EkfConfig {
            process_noise_mps2: sigma_a,
            max_substep_s: h,
            target_accel_noise_mps3: sigma_j,
        };
        let inputs = |h: f64| Inputs {
            a_x,
            known: None,
            q: sigma_a * sigma_a,
            estimated: sigma_j.map(|s| (v_x, s * s)),
            h,
            substeps: 1,
        };
        // Heun's P alone (`propagate::<false>`), or None where it is not positive definite.
        let error = |h: f64| {
            let mut ekf = Ekf::from_parts_augmented(x.into(), from_m5(&p), cfg(h)).unwrap();
            match ekf.propagate::<false>(&inputs(h)) {
                Err(EkfError::NotPositiveDefinite { .. }) => return None,
                done => done.unwrap(),
            }
            let got = ekf.covariance_augmented();
            let symmetric = (0..5).all(|i| (0..5).all(|j| got[i][j].to_bits() == got[j][i].to_bits()));
            assert!(symmetric, "case {case}: not exactly symmetric");
            let v = estimate.then_some(v_x);
            let (want_x, want_p) = reference_predict((x, p), h, a_x, v, (sigma_a * sigma_a, qj), 100);
            let mut dx = Vector5::from(ekf.mean_augmented()) - want_x;
            dx[1] = wrap_angle(dx[1]);
            // RK4's local error, O(h⁵): 2e-9 at most here (h = 20 ms, rates |V|/r ≤ 2 /s).
            assert!(dx.amax() <= 1e-8, "case {case}: the state's RK4 is {dx:?} from the reference");
            // In the scale of the initial P, the same for both substeps (the final P's
            // variances grow with h).
            Some(scaled_difference(&got, &want_p, &p))
        };
        // `predict_moving` is Heun's P where that is positive definite, RK4's elsewhere.
        for h in [0.02, 0.01] {
            let mut ekf = Ekf::from_parts_augmented(x.into(), from_m5(&p), cfg(h)).unwrap();
            ekf.predict_moving(h, a_x, Some(v_x), None).unwrap();
            let mut alone = Ekf::from_parts_augmented(x.into(), from_m5(&p), cfg(h)).unwrap();
            if alone.propagate::<false>(&inputs(h)).is_err() {
                alone.propagate::<true>(&inputs(h)).unwrap();
            }
            assert_eq!(ekf, alone, "case {case}");
        }
        let (Some(e1), Some(e2)) = (error(0.02), error(0.01)) else {
            fallbacks += 1;
            continue;
        };
        let ratio = e1 / e2;
        assert!((6.0..10.5).contains(&ratio), "case {case}: error {e1:e} at h, {e2:e} at h/2, ratio {ratio}");
        (ratio_min, ratio_max, worst) = (ratio_min.min(ratio), ratio_max.max(ratio), worst.max(e2));
    }
    // These covariances are often far more ill-conditioned than a tracking filter's (σ_θ
    // down to 1e-5 rad against σ_V up to 10 m/s at r ≥ 5 m, a 20 ms step): 45 of the 300
    // lose definiteness by Heun in one step and take RK4's P. Most must not.
    assert!(fallbacks <= 75, "{fallbacks} of 300 cases not positive definite by Heun");
    eprintln!(
        "error ratio h / (h/2) {ratio_min:.2} … {ratio_max:.2}; worst scaled error at h = 10 ms {worst:e}; \
         {fallbacks} cases to RK4"
    );
}
