//! `lasso report` and the campaign's files: every figure listed for the thesis scenarios,
//! each a valid PNG (signature, IHDR of a sensible size) or SVG, in a temp directory.

mod common;
use common::{TempDir, exe, scenario_path as scenario};
use std::path::{Path, PathBuf};
use std::process::Command;

fn lasso(args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(exe()).args(args).output().unwrap();
    assert!(out.status.success(), "lasso {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A PNG: its signature, an IHDR chunk, and a size a person can read.
fn assert_png(path: &Path) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "{}: not a PNG", path.display());
    assert_eq!(&b[12..16], b"IHDR", "{}", path.display());
    let w = u32::from_be_bytes(b[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(b[20..24].try_into().unwrap());
    assert!((600..=4000).contains(&w) && (400..=4000).contains(&h), "{}: {w}×{h}", path.display());
    assert!(b.len() > 20_000, "{}: only {} bytes (blank?)", path.display(), b.len());
}

/// An SVG: an `<svg` root that closes, with text (titles, labels) and drawn paths.
fn assert_svg(path: &Path) {
    let s = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(s.contains("<svg") && s.trim_end().ends_with("</svg>"), "{}", path.display());
    assert!(s.contains("<text") && (s.contains("<polyline") || s.contains("<path")), "{}", path.display());
    assert!(s.len() > 20_000, "{}: only {} bytes", path.display(), s.len());
}

const ENGAGEMENT: [&str; 9] = [
    "trajectories",
    "y_x",
    "headings",
    "speeds",
    "accel_longitudinal",
    "accel_lateral",
    "link_lengths",
    "open_end",
    "states_x",
];
const LIDAR: [&str; 4] = ["lidar_range", "lidar_bearing", "estimate", "estimate_error"];

fn record_and_report(dir: &Path, scenario_file: Option<&Path>, format: &str) -> PathBuf {
    let rec = dir.join("r.lasso");
    let mut args: Vec<&std::ffi::OsStr> = vec!["sim".as_ref(), "--record".as_ref(), rec.as_os_str()];
    if let Some(f) = scenario_file {
        args.extend(["--scenario".as_ref(), f.as_os_str()]);
    }
    lasso(&args);
    let out = dir.join(format!("report-{format}"));
    let text = lasso(&[
        "report".as_ref(),
        rec.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--format".as_ref(),
        format.as_ref(),
    ]);
    assert!(text.contains("ticks"), "{text}");
    out
}

#[test]
fn the_thesis_report_has_every_engagement_figure_and_marks_the_lidar_ones_not_applicable() {
    let dir = TempDir::new("report-thesis");
    let out = record_and_report(&dir.0, None, "png");
    for name in ENGAGEMENT {
        assert_png(&out.join(format!("{name}.png")));
    }
    for name in LIDAR {
        assert!(!out.join(format!("{name}.png")).exists(), "{name} drawn for a perfect-state run");
    }
}

#[test]
fn the_thesis_lidar_report_has_every_figure_in_png_and_in_svg() {
    let dir = TempDir::new("report-lidar");
    let file = scenario("thesis-lidar.toml");
    for (format, check) in [("png", assert_png as fn(&Path)), ("svg", assert_svg)] {
        let out = record_and_report(&dir.0, Some(&file), format);
        for name in ENGAGEMENT.iter().chain(&LIDAR) {
            check(&out.join(format!("{name}.{format}")));
        }
    }
}

#[test]
fn a_real_time_recording_gets_its_latency_figure() {
    let dir = TempDir::new("report-rt");
    let runs = dir.0.join("runs");
    let out = Command::new(exe())
        .args(["run", "--mode", "realtime", "--set", "scenario.t_max_s=2", "--record-dir"])
        .arg(&runs)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("recording to"), "the path is said on stderr: {stderr}");
    let run = std::fs::read_dir(&runs).unwrap().flatten().next().unwrap().path();
    let rec = lasso_lab::record::read(&run.join("recording.lasso")).unwrap();
    // Four agents, the target and fusion; every sample of each in its buckets.
    assert_eq!(rec.latency.len(), 6);
    assert!(rec.latency.iter().all(|l| l.buckets.iter().map(|&c| u64::from(c)).sum::<u64>() == l.count));
    assert!(rec.summary.is_some());
    let report = dir.0.join("report");
    lasso(&[
        "report".as_ref(),
        run.join("recording.lasso").as_os_str(),
        "--out".as_ref(),
        report.as_os_str(),
    ]);
    assert_png(&report.join("latency.png"));
    assert_png(&report.join("latency_over_time.png"));
    assert_png(&report.join("trajectories.png"));
}

#[test]
fn a_campaign_with_out_writes_its_json_and_plot_and_nothing_without() {
    let dir = TempDir::new("campaign");
    let file = scenario("thesis.toml");
    let out = dir.0.join("c");
    let vary = "target.lateral_accel_mps2=uniform(-1,1)";
    let args: Vec<&std::ffi::OsStr> = vec![
        "campaign".as_ref(),
        "--scenario".as_ref(),
        file.as_os_str(),
        "--runs".as_ref(),
        "6".as_ref(),
        "--vary".as_ref(),
        vary.as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    lasso(&args);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("campaign.json")).unwrap()).unwrap();
    assert_eq!(json["runs"], 6);
    let rows = json["run_results"].as_array().unwrap();
    assert_eq!(rows.len(), 6);
    let contacts = rows.iter().filter(|r| r["outcome"] == "contact").count();
    assert_eq!(json["contacts"], contacts);
    for r in rows {
        let a = r["values"]["target.lateral_accel_mps2"].as_f64().unwrap();
        assert!((-1.0..1.0).contains(&a));
    }
    assert_png(&out.join("campaign.png"));
    // Without --out, nothing is written (here: the current directory stays empty).
    let cwd = dir.0.join("cwd");
    std::fs::create_dir_all(&cwd).unwrap();
    let st = Command::new(exe()).current_dir(&cwd).args(["campaign", "--runs", "2"]).output().unwrap();
    assert!(st.status.success());
    assert_eq!(std::fs::read_dir(&cwd).unwrap().count(), 0);
}
