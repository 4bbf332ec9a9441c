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
