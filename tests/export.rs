//! `lasso export`: the CSV keeps `sim --csv`'s columns text for text and reads back to the
//! recorded values; the MCAP, read with the `mcap` crate, reads back to them too.

mod common;
use common::{TempDir, exe};
use lasso_lab::export::mcap::{CommandMsg, EstimateMsg, StateMsg, TruthMsg};
use lasso_lab::record::{Recording, read};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn lasso(args: &[&std::ffi::OsStr]) {
    let out = Command::new(exe()).args(args).output().unwrap();
    assert!(out.status.success(), "lasso {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Records thesis-lidar with `sim --record` and `--csv` at once, and exports it.
fn recorded(dir: &Path) -> (Recording, PathBuf, PathBuf, PathBuf) {
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/thesis-lidar.toml");
    let (rec, sim_csv, exp_csv, mcap) =
        (dir.join("r.lasso"), dir.join("sim"), dir.join("exp"), dir.join("r.mcap"));
    lasso(&[
        "sim".as_ref(),
        "--scenario".as_ref(),
        scenario.as_os_str(),
        "--record".as_ref(),
        rec.as_os_str(),
        "--csv".as_ref(),
        sim_csv.as_os_str(),
    ]);
    lasso(&[
        "export".as_ref(),
        rec.as_os_str(),
        "--csv".as_ref(),
        exp_csv.as_os_str(),
        "--mcap".as_ref(),
        mcap.as_os_str(),
    ]);
    (read(&rec).unwrap(), sim_csv.join("timeseries.csv"), exp_csv.join("timeseries.csv"), mcap)
}

fn same(a: f64, b: f64, what: &str) {
    assert_eq!(a.to_bits(), b.to_bits(), "{what}: {a} vs {b}");
}

#[test]
fn the_csv_export_extends_sim_csv_and_reads_back_to_the_recorded_values() {
    let dir = TempDir::new("export-csv");
    let (rec, sim_csv, exp_csv, _) = recorded(&dir.0);
    let sim = std::fs::read_to_string(sim_csv).unwrap();
    let exp = std::fs::read_to_string(exp_csv).unwrap();
    let (sim_lines, exp_lines): (Vec<&str>, Vec<&str>) = (sim.lines().collect(), exp.lines().collect());
    assert_eq!(sim_lines.len(), exp_lines.len());
    assert_eq!(sim_lines.len(), rec.ticks.len() + 1);
    for (s, e) in sim_lines.iter().zip(&exp_lines) {
        assert!(e.starts_with(&format!("{s},")), "the export does not extend sim --csv:\n{s}\n{e}");
    }
    let cols: Vec<&str> = exp_lines[0].split(',').collect();
    let col = |name: &str| cols.iter().position(|c| *c == name).unwrap_or_else(|| panic!("no column {name}"));
    for (line, f) in exp_lines[1..].iter().zip(&rec.ticks) {
        let v: Vec<&str> = line.split(',').collect();
        let num = |name: &str| v[col(name)].parse::<f64>().unwrap();
        assert_eq!(v[col("tick")].parse::<u64>().unwrap(), f.tick);
        for (i, (s, c)) in f.states.iter().zip(&f.commands).enumerate() {
            let a = format!("agent{}_", i + 1);
            same(num(&format!("{a}x_m")), s.position_m[0], "x");
            same(num(&format!("{a}y_m")), s.position_m[1], "y");
            same(num(&format!("{a}speed_mps")), s.speed_mps, "speed");
            same(
                num(&format!("{a}u_alpha_radps")),
                f.next_states[i].applied_u_alpha_radps,
                "applied u_alpha",
            );
            same(num(&format!("{a}cmd_u_alpha_radps")), c.u_alpha_radps, "command u_alpha");
            same(num(&format!("{a}cmd_u_v_mps2")), c.u_v_mps2, "command u_V");
        }
        same(num("target_x_m"), f.truth.position_m[0], "target x");
        same(num("target_lateral_accel_mps2"), f.truth.lateral_accel_mps2, "target a_B");
        if let Some(e) = f.estimate.filter(|e| e.valid) {
            same(num("est_r_m"), e.mean[0], "estimate r");
            same(num("est_v_theta_mps"), e.mean[3], "estimate V_theta");
            assert_eq!(num("fixes") as u64, e.fixes);
        }
    }
}

#[test]
fn the_mcap_export_reads_back_to_the_recorded_values_with_the_mcap_crate() {
    let dir = TempDir::new("export-mcap");
    let (rec, _, _, mcap) = recorded(&dir.0);
    let bytes = std::fs::read(mcap).unwrap();
    let mut by_topic: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m.channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        by_topic.entry(m.channel.topic.clone()).or_default().push(m.data.into_owned());
    }
    let n = rec.ticks.len();
    for i in 1..=4 {
        let states = &by_topic[&format!("/agent/{i}/state")];
        let next = &by_topic[&format!("/agent/{i}/next_state")];
        let commands = &by_topic[&format!("/agent/{i}/command")];
        assert_eq!((states.len(), next.len(), commands.len()), (n, n, n));
        for (k, f) in rec.ticks.iter().enumerate() {
            let s: StateMsg = serde_json::from_slice(&states[k]).unwrap();
            assert_eq!((s.tick, s.value), (f.tick, f.states[i - 1]));
            let s: StateMsg = serde_json::from_slice(&next[k]).unwrap();
            assert_eq!(s.value, f.next_states[i - 1]);
            let c: CommandMsg = serde_json::from_slice(&commands[k]).unwrap();
            assert_eq!(c.value, f.commands[i - 1]);
        }
    }
    let truths = &by_topic["/target/truth"];
    let estimates = &by_topic["/fusion/estimate"];
    assert_eq!((truths.len(), estimates.len(), by_topic["/diagnostics"].len()), (n, n, n));
    for (k, f) in rec.ticks.iter().enumerate() {
        let t: TruthMsg = serde_json::from_slice(&truths[k]).unwrap();
        assert_eq!(t.value, f.truth);
        let e: EstimateMsg = serde_json::from_slice(&estimates[k]).unwrap();
        assert_eq!(Some(e.value), f.estimate);
    }
    let summary: serde_json::Value = serde_json::from_slice(&by_topic["/run/summary"][0]).unwrap();
    assert_eq!(Some(summary), rec.summary);
}

#[test]
fn obstacles_travel_in_the_csv_and_mcap_exports_where_their_velocity_takes_them() {
    let dir = TempDir::new("export-obstacles");
    let scenario = dir.0.join("obstacles.toml");
    std::fs::write(
        &scenario,
        "[scenario]\nt_max_s = 2\n[[obstacles]]\nposition_m = [-100, 50]\nradius_m = 2\nvelocity_mps = [1.5, -0.5]\n",
    )
    .unwrap();
    let (rec, csv_dir, mcap) = (dir.0.join("o.lasso"), dir.0.join("csv"), dir.0.join("o.mcap"));
    lasso(&[
        "sim".as_ref(),
        "--scenario".as_ref(),
        scenario.as_os_str(),
        "--record".as_ref(),
        rec.as_os_str(),
    ]);
    lasso(&[
        "export".as_ref(),
        rec.as_os_str(),
        "--csv".as_ref(),
        csv_dir.as_os_str(),
        "--mcap".as_ref(),
        mcap.as_os_str(),
    ]);
    let rec = read(&rec).unwrap();
    let text = std::fs::read_to_string(csv_dir.join("timeseries.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col =
        |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    let (x, y, r) = (col("obstacle1_x_m"), col("obstacle1_y_m"), col("obstacle1_radius_m"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), rec.ticks.len());
    for (row, f) in rows.iter().zip(&rec.ticks) {
        let at = |i: usize| row[i].parse::<f64>().unwrap();
        same(at(x), -100.0 + 1.5 * f.t_s, "obstacle x");
        same(at(y), 50.0 - 0.5 * f.t_s, "obstacle y");
        same(at(r), 2.0, "obstacle radius");
    }
    let bytes = std::fs::read(mcap).unwrap();
    let msgs: Vec<lasso_lab::export::mcap::ObstacleMsg> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/obstacle/1")
        .map(|m| serde_json::from_slice::<serde_json::Value>(&m.data).unwrap())
        .map(|v| serde_json::from_value(v).unwrap())
        .collect();
    assert_eq!(msgs.len(), rec.ticks.len());
    let last = (msgs.last().unwrap(), rec.ticks.last().unwrap());
    same(last.0.position_m[0], -100.0 + 1.5 * last.1.t_s, "mcap obstacle x");
    assert_eq!((last.0.obstacle, last.0.radius_m, last.0.velocity_mps), (1, 2.0, [1.5, -0.5]));
}

#[test]
fn fusion_obstacle_tracks_travel_in_the_recording_the_csvs_and_the_mcap() {
    use lasso_core::obstacle::TrackSnapshot;
    let dir = TempDir::new("export-tracks");
    // obstacle-static.toml with lidar: fusion tracks its one obstacle from the first scans.
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/obstacle-static.toml");
    let (rec_path, sim_dir, exp_dir, mcap_path) =
        (dir.0.join("t.lasso"), dir.0.join("sim"), dir.0.join("exp"), dir.0.join("t.mcap"));
    let sets = ["sensing.mode=lidar", "scenario.t_max_s=4"];
    use std::ffi::OsStr;
    let mut args: Vec<&OsStr> = vec![OsStr::new("sim"), OsStr::new("--scenario"), scenario.as_os_str()];
    for s in &sets {
        args.extend([OsStr::new("--set"), OsStr::new(s)]);
    }
    args.extend([OsStr::new("--record"), rec_path.as_os_str(), OsStr::new("--csv"), sim_dir.as_os_str()]);
    lasso(&args);
    lasso(&[
        "export".as_ref(),
        rec_path.as_os_str(),
        "--csv".as_ref(),
        exp_dir.as_os_str(),
        "--mcap".as_ref(),
        mcap_path.as_os_str(),
    ]);
    let rec = read(&rec_path).unwrap();
    let s = rec.scenario().unwrap();
    let ob = s.obstacles()[0];

    // The recording holds, tick by tick, exactly the tracks the engine's fusion had.
    let mut engine_tracks: Vec<Vec<TrackSnapshot>> = Vec::new();
    lasso_world::Engine::new(&s, 0).run(|r| engine_tracks.push(r.tracks.to_vec()));
    let recorded: Vec<Vec<TrackSnapshot>> = rec.ticks.iter().map(|f| f.tracks.clone()).collect();
    assert_eq!(recorded.len(), engine_tracks.len());
    assert!(recorded == engine_tracks, "the recorded tracks are not the engine's");
    // ... and they are the obstacle's: confirmed within a few scans, near the truth, the
    // radius the guidance avoids widened by at least 3σ of the centre and of the radius.
    let confirmed_from = rec.ticks.iter().position(|f| f.tracks.iter().any(|t| t.confirmed)).unwrap();
    assert!(rec.ticks[confirmed_from].t_s < 0.5, "confirmed only at {} s", rec.ticks[confirmed_from].t_s);
    for f in &rec.ticks[confirmed_from..] {
        let t = TrackSnapshot::of_obstacle(&f.tracks, &ob, f.t_s).expect("the obstacle's track");
        assert!((t.centre() - ob.centre_at(f.t_s)).norm() < 0.2, "{t:?} at {} s", f.t_s);
        assert!((t.radius_m - ob.radius_m).abs() < 0.2, "{t:?}");
        let widen = t.view_radius_m - t.radius_m;
        let s3 = 3.0 * t.sigmas[0].max(t.sigmas[1]).max(t.sigmas[4]);
        assert!(widen >= s3 * (1.0 - 1e-12) && widen <= 3.0 * 2f64.sqrt() * s3, "{t:?}");
    }

    // sim --csv: the track columns of obstacle 1 are that track, bit for bit; the export
    // extends sim --csv; tracks.csv has one row per recorded track and tick.
    let sim = std::fs::read_to_string(sim_dir.join("timeseries.csv")).unwrap();
    let exp = std::fs::read_to_string(exp_dir.join("timeseries.csv")).unwrap();
    for (a, b) in sim.lines().zip(exp.lines()) {
        assert!(b.starts_with(&format!("{a},")), "the export does not extend sim --csv");
    }
    let mut lines = sim.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col =
        |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    let (id, x, vr, keep, err) = (
        col("obstacle1_track_id"),
        col("obstacle1_track_x_m"),
        col("obstacle1_track_view_radius_m"),
        col("obstacle1_track_keep_out_m"),
        col("obstacle1_track_centre_error_m"),
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), rec.ticks.len());
    for (row, f) in rows.iter().zip(&rec.ticks) {
        match TrackSnapshot::of_obstacle(&f.tracks, &ob, f.t_s) {
            Some(t) => {
                assert_eq!(row[id], t.id.to_string());
                same(row[x].parse().unwrap(), t.centre_m[0], "track x");
                same(row[vr].parse().unwrap(), t.view_radius_m, "view radius");
                same(row[keep].parse().unwrap(), t.view_radius_m + s.guidance.obstacle_margin_m, "keep-out");
                same(row[err].parse().unwrap(), (t.centre() - ob.centre_at(f.t_s)).norm(), "centre error");
            }
            None => assert!(row[id].is_empty() && row[x].is_empty()),
        }
    }
    let long = std::fs::read_to_string(sim_dir.join("tracks.csv")).unwrap();
    assert_eq!(long.lines().count() - 1, recorded.iter().map(Vec::len).sum::<usize>());

    // MCAP: one message on /fusion/track/<id> per tick the track exists.
    let bytes = std::fs::read(mcap_path).unwrap();
    let mut per_topic: BTreeMap<String, Vec<lasso_lab::export::mcap::ObstacleTrackMsg>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()) {
        if m.channel.topic.starts_with("/fusion/track/") {
            per_topic
                .entry(m.channel.topic.clone())
                .or_default()
                .push(serde_json::from_slice(&m.data).unwrap());
        }
    }
    let mut ids: BTreeMap<u64, usize> = BTreeMap::new();
    for t in recorded.iter().flatten() {
        *ids.entry(t.id).or_default() += 1;
    }
    assert_eq!(per_topic.len(), ids.len());
    for (tid, n) in &ids {
        let msgs = &per_topic[&format!("/fusion/track/{tid}")];
        assert_eq!(msgs.len(), *n);
        let last = msgs.last().unwrap();
        let f = rec.ticks.iter().rev().find(|f| f.tracks.iter().any(|t| t.id == *tid)).unwrap();
        assert_eq!((last.tick, &last.value.track), (f.tick, f.tracks.iter().find(|t| t.id == *tid).unwrap()));
    }

    // Without obstacles no tracks frame is written: header, ticks and summary only.
    let (plain, plain_dir) = (dir.0.join("p.lasso"), dir.0.join("p"));
    let lidar = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/thesis-lidar.toml");
    lasso(&[
        "sim".as_ref(),
        "--scenario".as_ref(),
        lidar.as_os_str(),
        "--set".as_ref(),
        "scenario.t_max_s=1".as_ref(),
        "--record".as_ref(),
        plain.as_os_str(),
        "--csv".as_ref(),
        plain_dir.as_os_str(),
    ]);
    let p = read(&plain).unwrap();
    assert_eq!(p.frames, p.ticks.len() as u64 + 2);
    assert!(p.ticks.iter().all(|f| f.tracks.is_empty()));
    assert!(!plain_dir.join("tracks.csv").exists());
    let plain_header = std::fs::read_to_string(plain_dir.join("timeseries.csv")).unwrap();
    assert!(!plain_header.lines().next().unwrap().contains("track"));
}
