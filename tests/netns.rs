//! Two computers (issue 13 item 3): `lasso run --listen … --remote-agent-ids 3,4` and
//! `lasso host --connect … --agent-ids 3,4`.
//!
//! - **On two "computers"**: two network namespaces joined by a veth pair, with addresses
//!   only inside them, and each side in a mount namespace of its own with a private
//!   `/dev/shm` (a tmpfs) and TMPDIR — network namespaces alone share `/dev/shm` and the
//!   path-bound Unix sockets of iceoryx2's events, and the two sides would then see each
//!   other's shared memory. Everything is removed afterwards, also when the test fails
//!   ([`Net`]'s `Drop`); where namespaces cannot be created (not root, no `ip`) the test
//!   says so and skips.
//! - **On one machine** over loopback (no root needed): the handshake's refusals and the
//!   remote's watch of the supervisor.

mod common;

use common::*;
use lasso_core::scenario::Scenario;
use lasso_world::Engine;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Two network namespaces `a` (10.213.0.1) and `b` (10.213.0.2) joined by a veth pair;
/// removed on drop.
struct Net {
    a: String,
    b: String,
    veth: String,
}

const ADDR_A: &str = "10.213.0.1";

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip").args(args).output().map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

impl Net {
    /// The namespaces of test `tag`, or why they cannot be made.
    fn create(tag: &str) -> Result<Net, String> {
        let pid = std::process::id();
        let net = Net {
            a: format!("lasso-{tag}-{pid}-a"),
            b: format!("lasso-{tag}-{pid}-b"),
            veth: format!("lv{tag}{pid}"),
        };
        let peer = format!("{}p", net.veth);
        // Not root, or no `ip`: this fails first, and the caller skips.
        ip(&["netns", "add", &net.a])?;
        ip(&["netns", "add", &net.b])?;
        ip(&["link", "add", &net.veth, "type", "veth", "peer", "name", &peer])?;
        ip(&["link", "set", &net.veth, "netns", &net.a])?;
        ip(&["link", "set", &peer, "netns", &net.b])?;
        for (ns, dev, addr) in [(&net.a, &net.veth, ADDR_A), (&net.b, &peer, "10.213.0.2")] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(net)
    }

    /// `lasso ARGS` in namespace `side` (0: a, 1: b), in a mount namespace with a private
    /// /dev/shm and a private /tmp (its TMPDIR; a tmpfs on /tmp rather than a directory in
    /// it keeps the paths short: iceoryx2's event sockets live under the run's root, and a
    /// Unix socket's path has at most 107 bytes). After it exits, the shell names anything
    /// left in either: both vanish with the mount namespace, so they are checked from inside.
    fn lasso(&self, side: usize, args: &[&str]) -> Child {
        let ns = if side == 0 { &self.a } else { &self.b };
        let script = format!(
            "mount --make-rprivate / && mount -t tmpfs x /dev/shm && mount -t tmpfs y /tmp && export TMPDIR=/tmp \
             && {} {}; rc=$?; left=$(find /dev/shm /tmp -mindepth 1); \
             [ -n \"$left\" ] && echo \"LEFT BEHIND: $left\" >&2; exit $rc",
            exe().display(),
            args.join(" ")
        );
        Command::new("ip")
            .args(["netns", "exec", ns, "unshare", "-m", "sh", "-c", &script])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end inside it, and with it its peer.
        let _ = ip(&["netns", "del", &self.a]);
        let _ = ip(&["netns", "del", &self.b]);
        let _ = ip(&["link", "del", &self.veth]);
    }
}

/// Waits for `child` (a watchdog kills it after `limit`) and returns its output.
fn finish(child: Child, limit: Duration, what: &str) -> Output {
    let pid = child.id();
    let start = Instant::now();
    let watchdog = std::thread::spawn(move || {
        while start.elapsed() < limit {
            if !alive(pid) {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ =
            nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), nix::sys::signal::Signal::SIGKILL);
    });
    let out = child.wait_with_output().unwrap();
    let _ = watchdog.join();
    assert!(start.elapsed() < limit, "watchdog: {what} did not end within {limit:?}");
    out
}

/// Every process on this machine whose command line (arguments joined by spaces) holds
/// `needle`.
fn processes_with(needle: &str) -> Vec<u32> {
    let me = std::process::id();
    std::fs::read_dir("/proc")
        .map(|d| {
            d.flatten()
                .filter_map(|p| p.file_name().to_string_lossy().parse::<u32>().ok())
                .filter(|&pid| pid != me && alive(pid))
                .filter(|pid| {
                    std::fs::read(format!("/proc/{pid}/cmdline"))
                        .is_ok_and(|c| String::from_utf8_lossy(&c).replace('\0', " ").contains(needle))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// No process of run `run_id` runs.
fn assert_no_process(run_id: &str) {
    let procs = processes_with(run_id);
    assert!(procs.is_empty(), "processes of run {run_id} still alive: {procs:?}");
}

fn json(out: &Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)))
}

#[test]
fn two_network_namespaces_run_lockstep_across_a_veth_and_reproduce_sim_bit_for_bit() {
    lockstep_across_namespaces("ls", None);
}

#[test]
fn two_network_namespaces_reproduce_sim_bit_for_bit_with_lidar_scans_crossing_the_veth() {
    lockstep_across_namespaces("ll", Some("thesis-lidar.toml"));
}

/// A lockstep run of the shipped scenario `file` (the thesis without) with agents 3 and 4
/// in namespace b equals `sim`, and leaves nothing behind.
fn lockstep_across_namespaces(tag: &str, file: Option<&str>) {
    let net = match Net::create(tag) {
        Ok(n) => n,
        Err(why) => {
            eprintln!("skipped: cannot create network namespaces here ({why})");
            return;
        }
    };
    let listen = format!("tcp/{ADDR_A}:17447");
    let path = file.map(|f| scenario_path(f).display().to_string());
    let mut run = vec!["run", "--no-record", "--json", "--listen", &listen, "--remote-agent-ids", "3,4"];
    if let Some(p) = &path {
        run.extend(["--scenario", p]);
    }
    let sup = net.lasso(0, &run);
    let host = net.lasso(1, &["host", "--connect", &listen, "--agent-ids", "3,4", "--patience", "30"]);
    let sup = finish(sup, Duration::from_secs(120), "the supervisor");
    let host = finish(host, Duration::from_secs(120), "the remote host");
    let (sup_err, host_err) = (String::from_utf8_lossy(&sup.stderr), String::from_utf8_lossy(&host.stderr));
    assert!(sup.status.success() && host.status.success(), "supervisor: {sup_err}\nhost: {host_err}");
    let v = json(&sup);
    let s = file.map_or_else(Scenario::default, scenario_file);
    let sim = Engine::new(&s, 0).run(|_| {});
    assert_eq!(v["trajectory_hash"].as_str(), Some(sim.trajectory_hash.as_str()), "{v}");
    assert_eq!(v["outcome"].as_str(), Some(sim.outcome.as_str()));
    assert_eq!(v["t_contact_s"].as_f64(), sim.t_contact_s);
    assert_eq!(v["contact_agent"].as_u64(), sim.contact_agent.map(u64::from));
    assert_eq!(v["hosts"], 2);
    assert_eq!(v["latency_us"].as_object().map(|l| l.len()), Some(4), "the remote agents' reports crossed");
    // Both namespaces share this machine's CLOCK_MONOTONIC: the offset is within the round trip.
    let (offset, rtt) =
        (v["hosts_clock_offset_us"].as_f64().unwrap(), v["hosts_clock_rtt_us"].as_f64().unwrap());
    assert!(offset.abs() <= rtt / 2.0 + 1.0, "offset {offset} µs, round trip {rtt} µs");
    eprintln!("clock offset {offset:+.1} µs, round trip {rtt:.1} µs; host: {}", host_err.trim());
    for err in [&sup_err, &host_err] {
        assert!(!err.contains("LEFT BEHIND"), "{err}");
    }
    assert!(host_err.contains("exited cleanly"), "{host_err}");
    assert_no_process(v["run_id"].as_str().unwrap());
}

#[test]
fn a_real_time_run_across_namespaces_whose_veth_goes_down_for_two_seconds_ends_in_contact_with_the_outage_reported()
 {
    let net = match Net::create("rt") {
        Ok(n) => n,
        Err(why) => {
            eprintln!("skipped: cannot create network namespaces here ({why})");
            return;
        }
    };
    let listen = format!("tcp/{ADDR_A}:17447");
    let run = [
        "run",
        "--no-record",
        "--json",
        "--mode",
        "realtime",
        "--listen",
        &listen,
        "--remote-agent-ids",
        "3,4",
    ];
    let sup = net.lasso(0, &run);
    let host = net.lasso(1, &["host", "--connect", &listen, "--agent-ids", "3,4", "--patience", "30"]);
    // Once the remote agents run, give the run 3 s, then cut the wire for 2 s.
    let remote_agents =
        || processes_with("agent").into_iter().filter(|p| processes_with("--host 1").contains(p)).count();
    wait_until("the remote agents start", Duration::from_secs(60), || remote_agents() >= 2);
    std::thread::sleep(Duration::from_secs(3));
    ip(&["-n", &net.a, "link", "set", &net.veth, "down"]).unwrap();
    std::thread::sleep(Duration::from_secs(2));
    ip(&["-n", &net.a, "link", "set", &net.veth, "up"]).unwrap();
    let sup = finish(sup, Duration::from_secs(120), "the supervisor");
    let host = finish(host, Duration::from_secs(120), "the remote host");
    let (sup_err, host_err) = (String::from_utf8_lossy(&sup.stderr), String::from_utf8_lossy(&host.stderr));
    assert!(sup.status.success() && host.status.success(), "supervisor: {sup_err}\nhost: {host_err}");
    let v = json(&sup);
    assert_eq!(v["outcome"], "contact", "{v}");
    let faults = v["faults"].as_array().unwrap();
    let [f] = &faults[..] else { panic!("one fault: {faults:?}") };
    assert_eq!(
        (f["process"].as_str(), f["detected_by"].as_str(), f["cause"].as_str()),
        (Some("link:1"), Some("link"), Some("outage"))
    );
    assert!(f["recovered_after_ms"].as_f64().is_some(), "the remote agents rejoined: {f}");
    // Cut off, the remote agents held their last command, then flew straight; the others did not.
    let straight = |id: &str| v["latency_us"][id]["straight_ticks"].as_u64().unwrap();
    assert!(straight("3") > 0 && straight("4") > 0, "{}", v["latency_us"]);
    assert_eq!(straight("1"), 0);
    eprintln!("outage: {f}");
    for err in [&sup_err, &host_err] {
        assert!(!err.contains("LEFT BEHIND"), "{err}");
    }
    assert_no_process(v["run_id"].as_str().unwrap());
}

/// `lasso run --listen` on a free loopback port with `args`, and `lasso host` connecting
/// to it with `host_args`.
fn on_loopback(args: &[&str], host_args: &[&str]) -> (Child, Child) {
    let port = lasso_processes::hosts::free_port().unwrap();
    let ep = format!("tcp/127.0.0.1:{port}");
    let sup = Command::new(exe())
        .args(["run", "--no-record", "--json", "--listen", &ep])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let host = Command::new(exe())
        .args(["host", "--connect", &ep])
        .args(host_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    (sup, host)
}

#[test]
fn a_remote_host_of_another_build_refuses_by_name_and_so_does_the_supervisor() {
    let (sup, host) = on_loopback(
        &["--remote-agent-ids", "2"],
        &["--agent-ids", "2", "--pretend-build", "lasso 0.0.0 exe 0"],
    );
    let host = finish(host, Duration::from_secs(60), "the refusing host");
    let sup = finish(sup, Duration::from_secs(60), "the refused supervisor");
    let (sup_err, host_err) = (String::from_utf8_lossy(&sup.stderr), String::from_utf8_lossy(&host.stderr));
    assert_eq!(host.status.code(), Some(1), "{host_err}");
    assert!(host_err.contains("another build") && host_err.contains("lasso 0.0.0 exe 0"), "{host_err}");
    assert_eq!(sup.status.code(), Some(1), "{sup_err}");
    assert!(sup_err.contains("the remote host refused the run: another build"), "{sup_err}");
    assert_host_left_nothing(&host_err);
}

/// The run the host accepted or refused (it says so on stderr) left no directory, no shared
/// memory of its domain and no process.
fn assert_host_left_nothing(host_err: &str) {
    let run = host_err
        .split("host 1: run ")
        .nth(1)
        .and_then(|r| r.get(..16))
        .unwrap_or_else(|| panic!("the host names its run: {host_err}"));
    let id = u64::from_str_radix(run, 16).unwrap();
    let dir = std::env::temp_dir().join(format!("lasso-{run}-h1"));
    assert!(!dir.exists(), "{} left behind", dir.display());
    let left = shm_files(&lasso_core::transport::host_file_prefix(id, 1));
    assert!(left.is_empty(), "host 1's shared memory left behind: {left:?}");
    let procs: Vec<u32> =
        processes_with(run).into_iter().filter(|&p| processes_with("--host 1").contains(&p)).collect();
    assert!(procs.is_empty(), "host 1's processes still alive: {procs:?}");
}

#[test]
fn a_remote_host_told_other_agents_refuses_naming_both() {
    let (sup, host) = on_loopback(&["--remote-agent-ids", "3,4"], &["--agent-ids", "3"]);
    let host = finish(host, Duration::from_secs(60), "the refusing host");
    let sup = finish(sup, Duration::from_secs(60), "the refused supervisor");
    let host_err = String::from_utf8_lossy(&host.stderr);
    assert!(host_err.contains("other agents") && host_err.contains("[3, 4]"), "{host_err}");
    assert!(String::from_utf8_lossy(&sup.stderr).contains("refused the run: other agents"));
    assert_host_left_nothing(&host_err);
}

#[test]
fn a_remote_host_whose_supervisor_vanishes_stops_everything_and_fails_by_name() {
    let (mut sup, host) =
        on_loopback(&["--remote-agent-ids", "3,4"], &["--agent-ids", "3,4", "--patience", "3"]);
    let host_pid = host.id();
    // Once the remote agents run, SIGKILL the supervisor (its own children die with it).
    wait_until("the remote agents start", Duration::from_secs(60), || {
        children(host_pid).len() >= 4 // two links, two agents
    });
    let kids = children(host_pid);
    sup.kill().unwrap();
    sup.wait().unwrap();
    let host = finish(host, Duration::from_secs(30), "the abandoned host");
    let err = String::from_utf8_lossy(&host.stderr);
    assert_eq!(host.status.code(), Some(1), "{err}");
    assert!(err.contains("the supervisor vanished"), "{err}");
    for pid in kids {
        assert!(!alive(pid), "the host's process {pid} outlived it");
    }
    assert_host_left_nothing(&err);
    // The supervisor was killed: `lasso clean` removes its run; the host removed its own.
    let _ = Command::new(exe()).arg("clean").output();
}

#[test]
fn lasso_clean_removes_a_crashed_hosts_directory_and_files_and_leaves_its_live_supervisors() {
    let id = lasso_processes::launch::new_run_id();
    let tmp = std::env::temp_dir();
    // The supervisor's run (its owner alive: this test) and a remote host's of the same run
    // on the same machine whose owner is gone.
    let sup_dir = tmp.join(format!("lasso-{id:016x}"));
    let host_dir = tmp.join(format!("lasso-{id:016x}-h1"));
    std::fs::create_dir_all(&sup_dir).unwrap();
    std::fs::create_dir_all(&host_dir).unwrap();
    std::fs::write(sup_dir.join("supervisor.pid"), std::process::id().to_string()).unwrap();
    let mut gone = Command::new("true").spawn().unwrap();
    let dead = gone.id();
    gone.wait().unwrap();
    std::fs::write(host_dir.join("supervisor.pid"), dead.to_string()).unwrap();
    let h0 = format!("/dev/shm/{}clean-test", lasso_core::transport::host_file_prefix(id, 0));
    let h1 = format!("/dev/shm/{}clean-test", lasso_core::transport::host_file_prefix(id, 1));
    std::fs::write(&h0, b"").unwrap();
    std::fs::write(&h1, b"").unwrap();
    let out = Command::new(exe()).arg("clean").output().unwrap();
    let (h0_left, sup_left) = (std::path::Path::new(&h0).exists(), sup_dir.exists());
    let _ = std::fs::remove_file(&h0);
    let _ = std::fs::remove_dir_all(&sup_dir);
    assert!(out.status.success());
    assert!(!host_dir.exists(), "the crashed host's directory is removed");
    assert!(!std::path::Path::new(&h1).exists(), "the crashed host's shared memory is removed");
    assert!(h0_left && sup_left, "the live supervisor's run is left alone");
}
