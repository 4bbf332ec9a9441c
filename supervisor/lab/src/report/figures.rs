//! The thesis's figures, built from a run's [`Histories`] (its chapter 4: figures 9–17 with
//! perfect state, 21–23 for the lidar and the filter, 24–33 in closed loop).

use super::histories::{Context, Histories};
use super::latency::{latency_histograms, latency_over_time};
use super::plot::{Figure, GREY, INK, Note, PALETTE, Panel, Series, T_LABEL, agent_color};
use crate::record::LatencyRecord;
use lasso_world::summary::ESTIMATION_SETTLE_S;

const TARGET_CIRCLE: plotters::style::RGBColor = plotters::style::RGBColor(140, 86, 75);
const OBSTACLE: plotters::style::RGBColor = plotters::style::RGBColor(60, 60, 60);
/// Fusion's obstacle tracks.
const TRACK: plotters::style::RGBColor = plotters::style::RGBColor(0, 150, 200);
/// The obstacle and formation at the run's smallest clearance.
const NEAREST: plotters::style::RGBColor = plotters::style::RGBColor(230, 0, 230);
const WIDE: (u32, u32) = (1200, 720);
const GRID: (u32, u32) = (1500, 1050);

/// The thesis figure number: perfect state (ch. 4.1) or lidar closed loop (ch. 4.3).
fn fig(h: &Histories, perfect: u32, lidar: u32) -> String {
    format!("thesis fig. {}", if h.has_estimates() { lidar } else { perfect })
}

fn title(ctx: &Context, what: &str, figno: &str) -> String {
    format!("{what} — {} ({}; cf. {figno})", ctx.scenario, ctx.source)
}

/// A vertical dashed line at the start of gripping, spanning `series`' values.
fn grip_marker(h: &Histories, series: &[Series]) -> Option<Series> {
    let t = h.grip_start_s?;
    let ys = series.iter().flat_map(|s| s.points.iter().map(|p| p.1)).filter(|y| y.is_finite());
    let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
    lo.is_finite()
        .then(|| Series::dashed(format!("gripping from {t:.2} s"), GREY, vec![(t, lo), (t, hi)]).width(1))
}

fn time_panel(h: &Histories, title: &str, y_label: &str, mut series: Vec<Series>) -> Panel {
    if let Some(g) = grip_marker(h, &series) {
        series.push(g);
    }
    Panel {
        title: title.into(),
        x_label: T_LABEL.into(),
        y_label: y_label.into(),
        series,
        ..Panel::default()
    }
}

fn per_agent(h: &Histories, values: &[Vec<f64>]) -> Vec<Series> {
    values
        .iter()
        .enumerate()
        .map(|(i, v)| Series::line(format!("agent {}", i + 1), agent_color(i + 1), h.against_t(v)))
        .collect()
}

fn single(name: &str, fig_title: String, panel: Panel) -> Figure {
    Figure { name: name.into(), title: fig_title, panels: vec![panel], columns: 1, size: WIDE }
}

/// Every figure of a run. Figures that need what the run does not have (estimates with
/// perfect state, latency in lockstep) are left out; [`omitted`] says which.
pub fn all(
    h: &Histories,
    ctx: &Context,
    latency: &[LatencyRecord],
    kills_s: &[f64],
) -> Vec<(Figure, String)> {
    let mut out = vec![
        (
            trajectories(h, ctx),
            format!("{}: trajectories, formation snapshots every 2 s, open end dashed", fig(h, 9, 24)),
        ),
        (y_x(h, ctx), format!("{}: the cone function y_X", fig(h, 10, 25))),
        (headings(h, ctx), format!("{}: headings", fig(h, 11, 26))),
        (speeds(h, ctx), format!("{}: speeds", fig(h, 12, 27))),
        (accel(h, ctx, true), format!("{}: longitudinal accelerations", fig(h, 13, 28))),
        (accel(h, ctx, false), format!("{}: lateral accelerations", fig(h, 14, 29))),
        (links(h, ctx), format!("{}: chain link lengths", fig(h, 15, 30))),
        (open_end(h, ctx), format!("{}: the open-end angle θ_1n", fig(h, 16, 31))),
        (states_x(h, ctx), format!("{}: r_X, θ_X, V_r,X, V_θ,X", fig(h, 17, 32))),
    ];
    if h.has_estimates() {
        out.push((lidar(h, ctx, true), "thesis fig. 21: lidar range measurement vs truth".into()));
        out.push((lidar(h, ctx, false), "thesis fig. 22: lidar bearing measurement vs truth".into()));
        out.push((estimate(h, ctx), "thesis figs. 23, 33: EKF estimate vs truth".into()));
        out.push((estimate_error(h, ctx), "thesis figs. 23, 33: estimate error with ±3σ bounds".into()));
    }
    if h.has_tracks() && !ctx.obstacles.is_empty() {
        out.push((
            tracks(h, ctx),
            "fusion's obstacle tracks against the truth: centre error, radius, margin widening".into(),
        ));
    }
    if !latency.is_empty() {
        out.push((latency_histograms(ctx, latency), "per-process latency distributions".into()));
        out.push((latency_over_time(ctx, latency, kills_s), "latency and lateness over time".into()));
    }
    out
}

/// The figures [`all`] leaves out for this run, and why.
pub fn omitted(h: &Histories, latency: &[LatencyRecord]) -> Vec<(&'static str, &'static str)> {
    let mut v = Vec::new();
    if !h.has_estimates() {
        for name in ["lidar_range", "lidar_bearing", "estimate", "estimate_error"] {
            v.push((name, "n/a: perfect-state run (no lidar, no estimate)"));
        }
    }
    if !h.has_tracks() {
        v.push(("tracks", "n/a: no obstacle tracks recorded (perfect state, no obstacles, or not sim)"));
    }
    if latency.is_empty() {
        v.push(("latency", "n/a: no latency reports (sim, or a run that ended before them)"));
        v.push(("latency_over_time", "n/a: no latency reports"));
    }
    v
}

fn circle(c: (f64, f64), r: f64) -> Vec<(f64, f64)> {
    (0..=72)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 72.0;
            (c.0 + r * a.cos(), c.1 + r * a.sin())
        })
        .collect()
}

/// Figures 9, 24: trajectories with formation snapshots every 2 s.
pub fn trajectories(h: &Histories, ctx: &Context) -> Figure {
    let mut series: Vec<Series> = (0..h.n)
        .map(|i| Series::line(format!("agent {}", i + 1), agent_color(i + 1), h.agent_xy[i].clone()))
        .collect();
    series.push(Series::line("target centre", INK, h.target_xy.clone()));
    let mut notes = Vec::new();
    let step = ((2.0 / ctx.dt_s).round() as usize).max(1);
    let mut snaps: Vec<usize> = (0..h.len()).step_by(step).collect();
    if let Some(last) = h.len().checked_sub(1).filter(|l| snaps.last() != Some(l)) {
        // The last snapshot is the end; drop a 2-s one too close before it.
        if snaps.last().is_some_and(|&s| last - s < step / 2) {
            snaps.pop();
        }
        snaps.push(last);
    }
    let mut first_track_snapshot: Option<(usize, usize)> = None;
    for (j, &k) in snaps.iter().enumerate() {
        let first = j == 0;
        let pos: Vec<(f64, f64)> = (0..h.n).map(|i| h.agent_xy[i][k]).collect();
        let chain = Series::line("formation (chain)", GREY, pos.clone()).width(1);
        series.push(if first { chain } else { chain.unlabeled() });
        if let (Some(&a), Some(&b)) = (pos.first(), pos.last()) {
            let open = Series::dashed("open end (agent 1 – agent n)", GREY, vec![a, b]).width(1);
            series.push(if first { open } else { open.unlabeled() });
        }
        let tc = Series::line(
            "target circle at the snapshot",
            TARGET_CIRCLE,
            circle(h.target_xy[k], h.target_radius_m[k]),
        )
        .width(1);
        series.push(if first { tc } else { tc.unlabeled() });
        for (o, ob) in ctx.obstacles.iter().enumerate() {
            let c = ob.centre_at(h.t_s[k]);
            let disc =
                Series::line("obstacle at the snapshot", OBSTACLE, circle((c.x, c.y), ob.radius_m)).width(2);
            series.push(if first && o == 0 { disc } else { disc.unlabeled() });
            if let Some(m) = ctx.obstacle_margin_m {
                let kept = Series::dashed(
                    format!("clearance the guidance keeps (R_o + {m} m)"),
                    OBSTACLE,
                    circle((c.x, c.y), ob.radius_m + m),
                )
                .width(1);
                series.push(if first && o == 0 { kept } else { kept.unlabeled() });
            }
        }
        // Fusion's confirmed tracks as the guidance avoids them: the widened radius and,
        // dashed, the clearance kept beyond it.
        for (j2, tr) in h.tracks.get(k).into_iter().flatten().filter(|t| t.confirmed).enumerate() {
            let label = first_track_snapshot.is_none() || first_track_snapshot == Some((j, j2));
            first_track_snapshot.get_or_insert((j, j2));
            let disc = Series::line(
                "fusion's track: R̂ widened by its uncertainty",
                TRACK,
                circle((tr.centre_m[0], tr.centre_m[1]), tr.view_radius_m),
            )
            .width(1);
            series.push(if label { disc } else { disc.unlabeled() });
            if let Some(m) = ctx.obstacle_margin_m {
                let kept = Series::dashed(
                    format!("clearance the guidance keeps from the track (+ {m} m)"),
                    TRACK,
                    circle((tr.centre_m[0], tr.centre_m[1]), tr.view_radius_m + m),
                )
                .width(1);
                series.push(if label { kept } else { kept.unlabeled() });
            }
        }
        for (i, p) in pos.iter().enumerate() {
            series.push(Series::markers("", agent_color(i + 1), vec![*p]).width(3).unlabeled());
        }
        let c = h.target_xy[k];
        let t = h.t_s[k];
        let text = if (t - t.round()).abs() < 1e-9 { format!("{t:.0} s") } else { format!("{t:.2} s") };
        notes.push(Note { x: c.0 + h.target_radius_m[k] + 1.5, y: c.1, text });
    }
    for ob in ctx.obstacles.iter().filter(|o| o.velocity_mps != lasso_core::Vec2::ZERO) {
        let path = [h.t_s[0], h.t_s[h.len() - 1]].map(|t| ob.centre_at(t)).map(|c| (c.x, c.y));
        series.push(Series::dashed("", OBSTACLE, path.to_vec()).width(1).unlabeled());
    }
    // Where the swarm came nearest an obstacle: that obstacle, its formation and the gap.
    let nearest = (0..h.len())
        .filter_map(|k| {
            let pos: Vec<lasso_core::Vec2> =
                (0..h.n).map(|i| lasso_core::Vec2::new(h.agent_xy[i][k].0, h.agent_xy[i][k].1)).collect();
            lasso_core::obstacle::nearest(&pos, &ctx.obstacles, h.t_s[k]).map(|(c, _, o)| (c, k, o))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0));
    if let Some((c, k, o)) = nearest {
        let ob = &ctx.obstacles[o - 1];
        let centre = ob.centre_at(h.t_s[k]);
        let pos: Vec<(f64, f64)> = (0..h.n).map(|i| h.agent_xy[i][k]).collect();
        series.push(Series::line("formation at the smallest clearance", NEAREST, pos).width(2));
        series
            .push(Series::line("", NEAREST, circle((centre.x, centre.y), ob.radius_m)).width(2).unlabeled());
        notes.push(Note {
            x: centre.x + ob.radius_m + 1.0,
            y: centre.y - ob.radius_m - 2.0,
            text: format!("{c:.2} m at {:.2} s", h.t_s[k]),
        });
    }
    let clearance = ctx
        .min_obstacle_clearance_m
        .map(|c| format!("; {} obstacles, smallest clearance {c:.2} m", ctx.obstacles.len()))
        .unwrap_or_default();
    let panel = Panel {
        title: format!("snapshots every 2 s and at the end; times by the target{clearance}"),
        x_label: "x (m)".into(),
        y_label: "y (m)".into(),
        series,
        notes,
        equal_aspect: true,
        ..Panel::default()
    };
    Figure {
        name: "trajectories".into(),
        title: title(ctx, "Trajectories", &fig(h, 9, 24)),
        panels: vec![panel],
        columns: 1,
        size: (1300, 1050),
    }
}

/// Figures 10, 25.
pub fn y_x(h: &Histories, ctx: &Context) -> Figure {
    let t_end = h.t_s.last().copied().unwrap_or(0.0);
    let series = vec![
        Series::line("y_X", PALETTE[0], h.against_t(&h.y_x_m2)),
        Series::dashed("y_X = 0", GREY, vec![(0.0, 0.0), (t_end, 0.0)]).width(1),
    ];
    single(
        "y_x",
        title(ctx, "Cone function y_X of the virtual point", &fig(h, 10, 25)),
        time_panel(h, "y_X < 0: X is on a collision course with the target", "y_X (m²)", series),
    )
}

/// Figures 11, 26.
pub fn headings(h: &Histories, ctx: &Context) -> Figure {
    let mut series = per_agent(h, &h.heading_deg);
    series.push(Series::dashed("target", INK, h.against_t(&h.target_heading_deg)));
    single(
        "headings",
        title(ctx, "Headings", &fig(h, 11, 26)),
        time_panel(h, "heading α of each agent, β of the target", "heading (°)", series),
    )
}

/// Figures 12, 27.
pub fn speeds(h: &Histories, ctx: &Context) -> Figure {
    let mut series = per_agent(h, &h.speed_mps);
    series.push(Series::dashed("target", INK, h.against_t(&h.target_speed_mps)));
    single(
        "speeds",
        title(ctx, "Speeds", &fig(h, 12, 27)),
        time_panel(h, "speed V of each agent and of the target", "speed (m/s)", series),
    )
}

/// Figures 13–14, 28–29.
pub fn accel(h: &Histories, ctx: &Context, longitudinal: bool) -> Figure {
    let (name, what, sub, vals, figno) = if longitudinal {
        (
            "accel_longitudinal",
            "Longitudinal accelerations",
            "u_V applied (after the local limits)",
            &h.accel_lon_mps2,
            fig(h, 13, 28),
        )
    } else {
        (
            "accel_lateral",
            "Lateral accelerations",
            "V·u_α applied (after the local limits)",
            &h.accel_lat_mps2,
            fig(h, 14, 29),
        )
    };
    single(name, title(ctx, what, &figno), time_panel(h, sub, "acceleration (m/s²)", per_agent(h, vals)))
}

/// Figures 15, 30: the link lengths, and their change since t = 0 (links of equal length
/// overlap in the first panel; the second separates them and shows the drift).
pub fn links(h: &Histories, ctx: &Context) -> Figure {
    let name = |i: usize| format!("r_{}{}", i + 1, i + 2);
    let lengths = h
        .chain_m
        .iter()
        .enumerate()
        .map(|(i, v)| Series::line(name(i), agent_color(i + 1), h.against_t(v)))
        .collect();
    let changes = h
        .chain_m
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let v0 = v.first().copied().unwrap_or(0.0);
            let mm: Vec<f64> = v.iter().map(|x| (x - v0) * 1000.0).collect();
            Series::line(name(i), agent_color(i + 1), h.against_t(&mm))
        })
        .collect();
    Figure {
        name: "link_lengths".into(),
        title: title(ctx, "Chain link lengths", &fig(h, 15, 30)),
        panels: vec![
            time_panel(
                h,
                "distance between neighbours in the chain (rope links)",
                "link length (m)",
                lengths,
            ),
            time_panel(h, "change since t = 0", "r_ij(t) − r_ij(0) (mm)", changes),
        ],
        columns: 1,
        size: (1200, 1000),
    }
}

/// Figures 16, 31.
pub fn open_end(h: &Histories, ctx: &Context) -> Figure {
    let t_end = h.t_s.last().copied().unwrap_or(0.0);
    let series = vec![
        Series::line("θ_1n", PALETTE[0], h.against_t(&h.theta_1n_deg)),
        Series::dashed(
            format!("commanded {:.1}°", ctx.open_end_deg),
            GREY,
            vec![(0.0, ctx.open_end_deg), (t_end, ctx.open_end_deg)],
        )
        .width(1),
    ];
    single(
        "open_end",
        title(ctx, "Open-end angle", &fig(h, 16, 31)),
        time_panel(h, "bearing θ_1n from agent 1 to agent n", "θ_1n (°)", series),
    )
}

fn rel(h: &Histories, f: impl Fn(&lasso_core::kinematics::RelativeState) -> f64) -> Vec<f64> {
    h.rel_x.iter().map(f).collect()
}

const STATE_NAMES: [(&str, &str); 4] =
    [("r_X", "r_X (m)"), ("θ_X", "θ_X (°)"), ("V_r,X", "V_r,X (m/s)"), ("V_θ,X", "V_θ,X (m/s)")];

fn truth_state(h: &Histories, i: usize) -> Vec<f64> {
    match i {
        0 => rel(h, |r| r.r_m),
        1 => rel(h, |r| r.theta_rad.to_degrees()),
        2 => rel(h, |r| r.v_r_mps),
        _ => rel(h, |r| r.v_theta_mps),
    }
}

/// Figures 17, 32.
pub fn states_x(h: &Histories, ctx: &Context) -> Figure {
    let panels = (0..4)
        .map(|i| {
            let (name, label) = STATE_NAMES[i];
            time_panel(
                h,
                &format!("{name} (truth)"),
                label,
                vec![Series::line(name, PALETTE[i], h.against_t(&truth_state(h, i)))],
            )
        })
        .collect();
    Figure {
        name: "states_x".into(),
        title: title(ctx, "The target seen from the virtual point X", &fig(h, 17, 32)),
        panels,
        columns: 2,
        size: GRID,
    }
}

/// Wraps an angle difference into (−180°, 180°].
fn wrap_deg(d: f64) -> f64 {
    let w = d.rem_euclid(360.0);
    if w > 180.0 { w - 360.0 } else { w }
}

/// Figures 21 (range) and 22 (bearing): the lidar fix against the truth.
pub fn lidar(h: &Histories, ctx: &Context, range: bool) -> Figure {
    let (mut fix, mut err) = (Vec::new(), Vec::new());
    for (k, e) in h.estimate.iter().enumerate() {
        let Some(e) = e.filter(|e| e.fix_valid) else { continue };
        let t = h.t_s[k];
        let truth = &h.rel_x[k];
        if range {
            fix.push((t, e.fix[0]));
            err.push((t, e.fix[0] - truth.r_m));
        } else {
            fix.push((t, e.fix[1].to_degrees()));
            err.push((t, wrap_deg(e.fix[1].to_degrees() - truth.theta_rad.to_degrees())));
        }
    }
    let (name, what, unit, truth) = if range {
        ("lidar_range", "Lidar range measurement vs truth", "m", truth_state(h, 0))
    } else {
        ("lidar_bearing", "Lidar bearing measurement vs truth", "°", truth_state(h, 1))
    };
    let q = if range { "r_X" } else { "θ_X" };
    let top = time_panel(
        h,
        &format!("circle-fit {q} (measurement, at each scan) and truth"),
        &format!("{q} ({unit})"),
        vec![
            Series::line("truth", INK, h.against_t(&truth)),
            Series::markers("measurement (fit)", PALETTE[3], fix).width(2),
        ],
    );
    let bottom = time_panel(
        h,
        &format!("measurement − truth ({} scans)", err.len()),
        &format!("error ({unit})"),
        vec![Series::markers("measurement − truth", PALETTE[3], err).width(2)],
    );
    let figno = if range { "thesis fig. 21" } else { "thesis fig. 22" };
    Figure {
        name: name.into(),
        title: title(ctx, what, figno),
        panels: vec![top, bottom],
        columns: 1,
        size: (1200, 1000),
    }
}

fn estimate_component(e: &crate::record::EstimateRecord, i: usize) -> (f64, f64) {
    let s = e.sigmas()[i];
    if i == 1 { (e.mean[1].to_degrees(), s.to_degrees()) } else { (e.mean[i], s) }
}

/// Figures 23, 33: the estimate against the truth.
pub fn estimate(h: &Histories, ctx: &Context) -> Figure {
    let panels = (0..4)
        .map(|i| {
            let (name, label) = STATE_NAMES[i];
            let est: Vec<(f64, f64)> = h
                .estimate
                .iter()
                .zip(&h.t_s)
                .filter_map(|(e, &t)| e.filter(|e| e.valid).map(|e| (t, estimate_component(&e, i).0)))
                .collect();
            time_panel(
                h,
                &format!("{name}: EKF estimate and truth"),
                label,
                vec![
                    Series::line("truth", INK, h.against_t(&truth_state(h, i))).width(3),
                    Series::line("estimate", if i == 3 { PALETTE[0] } else { PALETTE[i] }, est).width(1),
                ],
            )
        })
        .collect();
    Figure {
        name: "estimate".into(),
        title: title(ctx, "Estimate vs truth", "thesis figs. 23, 33"),
        panels,
        columns: 2,
        size: GRID,
    }
}

/// Fusion's track of each obstacle against the truth (issue 14 items 3–4): the centre's
/// error with its 3σ (λ_max of the centre's covariance is bounded by the larger σ), the
/// estimated radius R̂ against the true one, and the widening 3√(σ_R² + λ_max) that the
/// guidance adds to R̂; each sample is the track nearest the obstacle's centre within its
/// disc ([`lasso_core::obstacle::TrackSnapshot::of_obstacle`]), unconfirmed tracks included.
pub fn tracks(h: &Histories, ctx: &Context) -> Figure {
    use lasso_core::obstacle::TrackSnapshot;
    let n_o = ctx.obstacles.len();
    let (mut err, mut err3, mut rad, mut widen) =
        (vec![Vec::new(); n_o], vec![Vec::new(); n_o], vec![Vec::new(); n_o], vec![Vec::new(); n_o]);
    for (k, ts) in h.tracks.iter().enumerate() {
        let t = h.t_s[k];
        for (o, ob) in ctx.obstacles.iter().enumerate() {
            let Some(tr) = TrackSnapshot::of_obstacle(ts, ob, t) else { continue };
            err[o].push((t, (tr.centre() - ob.centre_at(t)).norm()));
            err3[o].push((t, 3.0 * tr.sigmas[0].max(tr.sigmas[1])));
            rad[o].push((t, tr.radius_m));
            widen[o].push((t, tr.view_radius_m - tr.radius_m));
        }
    }
    let color = |o: usize| PALETTE[o % PALETTE.len()];
    let mut p1 = Vec::new();
    let mut p2 = Vec::new();
    let mut p3 = Vec::new();
    for o in 0..n_o {
        p1.push(
            Series::line(format!("obstacle {}: |ĉ − c|", o + 1), color(o), std::mem::take(&mut err[o]))
                .width(1),
        );
        p1.push(
            Series::dashed(format!("obstacle {}: 3σ", o + 1), color(o), std::mem::take(&mut err3[o]))
                .width(1),
        );
        p2.push(
            Series::line(format!("obstacle {}: R̂", o + 1), color(o), std::mem::take(&mut rad[o])).width(1),
        );
        let r = ctx.obstacles[o].radius_m;
        let span = [h.t_s[0], h.t_s[h.len() - 1]].map(|t| (t, r)).to_vec();
        p2.push(Series::dashed(format!("obstacle {}: R_o", o + 1), color(o), span).width(1));
        p3.push(
            Series::line(format!("obstacle {}", o + 1), color(o), std::mem::take(&mut widen[o])).width(1),
        );
    }
    let confirmed: Vec<(f64, f64)> = h
        .tracks
        .iter()
        .zip(&h.t_s)
        .map(|(ts, &t)| (t, ts.iter().filter(|x| x.confirmed).count() as f64))
        .collect();
    let panels = vec![
        time_panel(h, "centre error of each obstacle's track", "m", p1),
        time_panel(h, "estimated radius R̂ and the true R_o", "m", p2),
        time_panel(h, "margin widening 3√(σ_R² + λ_max(P_c)) added to R̂", "m", p3),
        time_panel(
            h,
            "confirmed tracks (the guidance avoids each)",
            "tracks",
            vec![Series::line("confirmed tracks", INK, confirmed).width(1)],
        ),
    ];
    let t = title(ctx, "Obstacle tracks against the truth", "issue 14");
    Figure { name: "tracks".into(), title: t, panels, columns: 2, size: GRID }
}

/// Figures 23, 33: the estimate's error with its ±3σ bounds, from the filter's first second on.
pub fn estimate_error(h: &Histories, ctx: &Context) -> Figure {
    let first = h.estimate.iter().zip(&h.t_s).find(|(e, _)| e.is_some_and(|e| e.valid)).map(|(_, &t)| t);
    let from = first.map_or(0.0, |t| t + ESTIMATION_SETTLE_S);
    let panels = (0..4)
        .map(|i| {
            let (name, label) = STATE_NAMES[i];
            let truth = truth_state(h, i);
            let (mut err, mut up, mut down) = (Vec::new(), Vec::new(), Vec::new());
            for (k, e) in h.estimate.iter().enumerate() {
                let Some(e) = e.filter(|e| e.valid) else { continue };
                let t = h.t_s[k];
                if t < from {
                    continue;
                }
                let (m, s) = estimate_component(&e, i);
                let d = if i == 1 { wrap_deg(m - truth[k]) } else { m - truth[k] };
                err.push((t, d));
                // σ grows between scans and shrinks at each update: the bound drawn is the
                // one after each update (the tick's fix).
                if e.fix_valid {
                    up.push((t, 3.0 * s));
                    down.push((t, -3.0 * s));
                }
            }
            let color = if i == 3 { PALETTE[0] } else { PALETTE[i] };
            time_panel(
                h,
                &format!("{name}: estimate − truth"),
                &format!("error in {label}"),
                vec![
                    Series::line("estimate − truth", color, err).width(1),
                    Series::line("±3σ after each update", PALETTE[3], up),
                    Series::line("", PALETTE[3], down).unlabeled(),
                ],
            )
        })
        .collect();
    let t = title(ctx, &format!("Estimate error with ±3σ bounds (from {from:.1} s)"), "thesis figs. 23, 33");
    Figure { name: "estimate_error".into(), title: t, panels, columns: 2, size: GRID }
}
