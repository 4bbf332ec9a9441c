//! The `lasso` binary: JSON output, CSV, exit codes, and malformed scenario files.

use std::path::PathBuf;
use std::process::{Command, Output};

fn lasso(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lasso")).args(args).output().expect("lasso runs")
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lasso-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn sim_json_prints_exactly_one_object_with_every_documented_field() {
    let out = lasso(&["sim", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim().lines().count(), 1, "stdout: {text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for key in [
        "outcome",
        "t_contact_s",
        "contact_agent",
        "contact_by_end_agent",
        "target_caged_at_contact",
        "n_agents",
        "steps",
        "y_x_initial",
        "y_x_final",
        "r_x_initial_m",
        "v_r_x_initial_mps",
        "v_theta_x_initial_mps",
        "open_end_final_deg",
        "max_link_drift_m",
        "max_accel_mps2",
        "limit_hits",
        "degenerate_steps",
        "trajectory_hash",
        "wall_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert_eq!(v["outcome"], "contact");
    assert_eq!(v["trajectory_hash"].as_str().unwrap().len(), 16);
}

#[test]
fn sim_csv_writes_one_row_per_step_with_the_documented_header() {
    let dir = temp_dir("csv");
    let out = lasso(&["sim", "--json", "--csv", dir.to_str().unwrap()]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let csv = std::fs::read_to_string(dir.join("timeseries.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "t_s",
        "phase",
        "agent4_accel_lat_mps2",
        "y_x_m2",
        "r_1_2_m",
        "r_3_4_m",
        "r_1_4_m",
        "theta_1_4_deg",
        "target_heading_deg",
    ] {
        assert!(header.contains(&col), "missing column {col}");
    }
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len() as u64, v["steps"].as_u64().unwrap());
    assert!(rows.iter().all(|r| r.split(',').count() == header.len()));
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn set_overrides_change_the_run() {
    let base: serde_json::Value = serde_json::from_slice(&lasso(&["sim", "--json"]).stdout).unwrap();
    let out = lasso(&["sim", "--json", "--set", "agents.2.speed_mps=10.5"]);
    let moved: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_ne!(base["trajectory_hash"], moved["trajectory_hash"]);
}

/// Twenty-odd malformed scenarios; each must exit 2 naming the offending key, never panic.
#[test]
fn malformed_scenario_files_exit_2_with_a_message_naming_the_key() {
    let thesis_agents = "[[agents]]\nposition_m = [13.6, 13.6]\n[[agents]]\nposition_m = [5.0, 8.6]\n[[agents]]\nposition_m = [5.0, -8.6]\n[[agents]]\nposition_m = [13.6, -13.6]\n";
    let cases: Vec<(&str, String, &str)> = vec![
        ("unknown-section", "[guidanse]\nw = -24.0\n".into(), "guidanse"),
        ("unknown-key", "[guidance]\nk_con = 1.0\n".into(), "k_con"),
        ("wrong-type", "[target]\nradius_m = \"five\"\n".into(), "radius_m"),
        ("negative-radius", "[target]\nradius_m = -5.0\n".into(), "target.radius_m"),
        ("zero-radius", "[target]\nradius_m = 0.0\n".into(), "target.radius_m"),
        ("zero-dt", "[scenario]\ndt_s = 0.0\n".into(), "scenario.dt_s"),
        ("nan-dt", "[scenario]\ndt_s = nan\n".into(), "scenario.dt_s"),
        ("negative-duration", "[scenario]\nt_max_s = -1.0\n".into(), "scenario.t_max_s"),
        ("two-agents", "[[agents]]\nposition_m = [0.0, 0.0]\n[[agents]]\nposition_m = [0.0, 20.0]\n".into(), "agents"),
        ("agent-inside-target", thesis_agents.replace("[5.0, 8.6]", "[150.0, 148.0]"), "agents.2.position_m"),
        ("zero-agent-speed", "[[agents]]\nposition_m = [13.6, 13.6]\nspeed_mps = 0.0\n[[agents]]\nposition_m = [5.0, 8.6]\n[[agents]]\nposition_m = [13.6, -13.6]\n".into(), "agents.1.speed_mps"),
        ("agent-without-position", "[[agents]]\nspeed_mps = 10.0\n".into(), "position_m"),
        ("nan-heading", thesis_agents.replace("[13.6, 13.6]\n", "[13.6, 13.6]\nheading_deg = nan\n"), "agents.1.heading_deg"),
        ("lambda-sum", "[guidance]\nlambda = [0.25, 0.25, 0.25, 0.3]\n".into(), "guidance.lambda"),
        ("lambda-negative", "[guidance]\nlambda = [0.5, 0.5, 0.25, -0.25]\n".into(), "guidance.lambda"),
        ("lambda-count", "[guidance]\nlambda = [0.5, 0.5]\n".into(), "guidance.lambda"),
        ("lambda-name", "[guidance]\nlambda = \"median\"\n".into(), "guidance.lambda"),
        ("w-positive", "[guidance]\nw = 3.0\n".into(), "guidance.w"),
        ("open-edge-too-short", thesis_agents.replace("[13.6, -13.6]", "[13.6, 5.0]").replace("[5.0, -8.6]", "[2.0, 0.0]"), "open edge"),
        ("perimeter-too-short", "[[agents]]\nposition_m = [0.0, 0.0]\n[[agents]]\nposition_m = [0.0, 3.0]\n[[agents]]\nposition_m = [11.0, 0.0]\n".into(), "perimeter"),
        ("missing-value", "[target]\nradius_m = \n".into(), "radius_m"),
        ("duplicate-key", "[target]\nradius_m = 5.0\nradius_m = 6.0\n".into(), "radius_m"),
        ("unknown-mode", "[sensing]\nmode = \"sonar\"\n".into(), "mode"),
        ("target-position-three-numbers", "[target]\nposition_m = [150.0, 150.0, 3.0]\n".into(), "position_m"),
        ("agent-position-three-numbers", thesis_agents.replace("[5.0, 8.6]", "[5.0, 8.6, 1.0]"), "position_m"),
        ("speed-bounds", "[limits]\nmin_speed_mps = 5.0\nmax_speed_mps = 4.0\n".into(), "limits.max_speed_mps"),
    ];
    assert!(cases.len() >= 20);
    let dir = temp_dir("malformed");
    for (name, body, key) in &cases {
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, body).unwrap();
        let out = lasso(&["sim", "--scenario", path.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: exit {:?}, stderr {err}", out.status.code());
        assert!(err.contains(key), "{name}: message does not name `{key}`: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!(out.stdout.is_empty(), "{name}: printed a result");
    }
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn bad_overrides_and_missing_files_exit_2() {
    for args in [
        vec!["sim", "--set", "guidance.k_con=2"],
        vec!["sim", "--set", "agents.9.speed_mps=2"],
        vec!["sim", "--set", "guidance.k_cone"],
        vec!["sim", "--set", "guidance.k_cone=fast"],
        vec!["sim", "--scenario", "/nonexistent/lasso.toml"],
    ] {
        let out = lasso(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"));
    }
}

#[test]
fn malformed_or_impossible_kills_exit_2_naming_the_problem() {
    for (kill, needle) in [
        ("agent:3", "PROCESS@SECONDS"),
        ("agent:9@2", "agents 1..=4"),
        ("agent:0@2", "agents 1..=4"),
        ("agent:two@2", "agent id"),
        ("robot@2", "unknown process"),
        ("fusion@soon", "not a number"),
        ("fusion@-1", "≥ 0"),
        ("target@NaN", "finite"),
        ("fusion@1e9", "t_max_s"),
    ] {
        let out = lasso(&["run", "--no-record", "--kill", kill]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "--kill {kill}: exit {:?}, stderr {err}", out.status.code());
        let process = kill.split('@').next().unwrap_or(kill);
        assert!(err.contains(needle) && err.contains(&format!("--kill {process}")), "--kill {kill}: {err}");
        assert!(!err.contains("panicked"));
    }
}

#[test]
fn bad_radio_options_exit_2_naming_the_option() {
    let rt = ["--hosts", "per-agent", "--mode", "realtime"];
    for (extra, option, needle) in [
        (&rt[..], ["--link-delay-ms", "-1"], "≥ 0"),
        (&rt[..], ["--link-delay-ms", "inf"], "finite"),
        (&rt[..], ["--link-delay-ms", "NaN"], "finite"),
        (&rt[..], ["--link-loss", "1"], "[0, 1)"),
        (&rt[..], ["--link-loss", "-0.1"], "[0, 1)"),
        (&rt[..], ["--link-loss", "NaN"], "[0, 1)"),
        (&["--mode", "realtime"][..], ["--link-delay-ms", "10"], "--hosts"),
        (&["--mode", "realtime"][..], ["--link-loss", "0.1"], "--hosts"),
        (&["--hosts", "per-agent"][..], ["--link-delay-ms", "10"], "--mode realtime"),
        (&["--hosts", "per-agent"][..], ["--link-loss", "0.1"], "--mode realtime"),
    ] {
        let arg = format!("{}={}", option[0], option[1]);
        let out = lasso(&[&["run", "--no-record"][..], extra, &[arg.as_str()]].concat());
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?} {option:?}: {err}");
        assert!(err.contains(option[0]) && err.contains(needle), "{extra:?} {option:?}: {err}");
        assert!(!err.contains("panicked"));
    }
}

#[test]
fn a_generated_formation_reads_back_and_sim_takes_more_agents_than_run() {
    let dir = temp_dir("formation");
    for (n, ok_for_run) in [(5usize, true), (65, false)] {
        let out = lasso(&["scenario", "--formation", "arc", "--agents", &n.to_string()]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8(out.stdout).unwrap();
        assert!(
            text.starts_with(&format!("# Made by: lasso scenario --formation arc --agents {n}")),
            "{text}"
        );
        let file = dir.join(format!("arc{n}.toml"));
        std::fs::write(&file, &text).unwrap();
        let s = lasso_core::scenario::Scenario::load(Some(&file), &[]).unwrap();
        assert_eq!(s.n_agents(), n);
        if !ok_for_run {
            let out = lasso(&["run", "--scenario", file.to_str().unwrap(), "--no-record"]);
            assert_eq!(out.status.code(), Some(2));
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains("MAX_AGENTS") && err.contains("64"), "{err}");
        }
    }
    let out = lasso(&["scenario", "--formation", "arc", "--agents", "2"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("formation.agents"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_guidance_json_is_one_object_keyed_by_n() {
    let out = lasso(&["bench", "guidance", "--agents", "4", "300", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    let m = v.as_object().unwrap();
    assert_eq!(m.keys().collect::<Vec<_>>(), vec!["300", "4"]);
    assert!(m["4"]["structured_us"]["p50"].as_f64().unwrap() > 0.0);
    assert!(m["4"]["svd_us"]["p99"].as_f64().unwrap() > 0.0);
    assert!(m["4"]["max_rel_diff"].as_f64().unwrap() < 1e-9);
    assert!(m["300"]["svd_us"].is_null() && m["300"]["max_rel_diff"].is_null());
    assert!(String::from_utf8_lossy(&out.stderr).contains("SVD skipped"));
}

#[test]
fn campaign_over_random_formations_is_reproducible_and_rejects_a_bad_range() {
    let args = [
        "campaign",
        "--formation",
        "arc",
        "--agents-range",
        "3..5",
        "--jitter-m",
        "0.3",
        "--runs",
        "6",
        "--jobs",
        "1",
        "--json",
    ];
    let (a, b) = (lasso(&args), lasso(&args));
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let v: serde_json::Value = serde_json::from_slice(&a.stdout).unwrap();
    assert_eq!(v["runs"], 6);
    assert!(v["outcomes"].get("invalid").is_none(), "{v}");
    assert_eq!(a.stdout, b.stdout, "same seed, same campaign");
    for range in ["5..3", "2..5", "three..5", "35"] {
        let out = lasso(&["campaign", "--formation", "arc", "--agents-range", range, "--runs", "1"]);
        assert_eq!(out.status.code(), Some(2), "{range}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(String::from_utf8_lossy(&out.stderr).contains("formation.agents_range"), "{range}");
    }
}

#[test]
fn campaign_over_random_obstacle_fields_counts_obstacle_collisions_on_their_own() {
    let args = ["campaign", "--obstacles", "3", "--runs", "8", "--jobs", "1", "--json"];
    let off = [&args[..], &["--set", "guidance.avoid_obstacles=false"]].concat();
    let (a, b, c) = (lasso(&args), lasso(&args), lasso(&off));
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    assert_eq!(a.stdout, b.stdout, "same seed, same fields, same campaign");
    for out in [&a, &c] {
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(v["outcomes"].get("invalid").is_none(), "{v}");
        let counted = v["outcomes"].get("obstacle_collision").and_then(|x| x.as_u64()).unwrap_or(0);
        assert_eq!(v["obstacle_collisions"].as_u64(), Some(counted), "{v}");
        assert!(v["min_obstacle_clearance_m"][1].is_f64(), "{v}");
    }
    // Without the avoidance the fields, which lie on the swarm's way, are met.
    let v: serde_json::Value = serde_json::from_slice(&c.stdout).unwrap();
    assert!(v["obstacle_collisions"].as_u64().unwrap() > 0, "{v}");
    for (bad, key) in [
        (&["campaign", "--runs", "1", "--obstacles", "0"][..], "obstacles"),
        (&["campaign", "--runs", "1", "--obstacles", "3", "--obstacle-radius-m=-1"][..], "obstacle_radius_m"),
    ] {
        let out = lasso(bad);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad:?}: {err}");
        assert!(err.contains(key), "{bad:?}: {err}");
    }
}

#[test]
fn bad_two_computer_options_exit_2_naming_the_problem() {
    let listen = ["--listen", "tcp/127.0.0.1:1"];
    for (args, needle) in [
        (&["--remote-agent-ids", "5"][..], "agent 5 is not one of the scenario's agents 1..=4"),
        (&["--remote-agent-ids", "0"][..], "agent 0 is not one of"),
        (&["--remote-agent-ids", "3,3"][..], "`agent:3` is placed twice"),
        (&["--remote-agent-ids", "3", "--hosts", "per-agent"][..], "--hosts and --listen"),
        (&["--remote-agent-ids", "3", "--kill", "link:1@2"][..], "host 1 is the remote host"),
    ] {
        let out = lasso(&[&["run", "--no-record"][..], &listen, args].concat());
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"));
    }
    // Each needs the other (clap's own usage error, also exit 2).
    for args in [&["run", "--listen", "tcp/0.0.0.0:7447"][..], &["run", "--remote-agent-ids", "3"][..]] {
        let out = lasso(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("required"), "{args:?}");
    }
    let out = lasso(&["host", "--connect", "tcp/127.0.0.1:1"]);
    assert_eq!(out.status.code(), Some(2), "lasso host without --agent-ids");
    assert!(String::from_utf8_lossy(&out.stderr).contains("--agent-ids"));
}
