//! `lasso bench ipc`: the iceoryx2 floor, the pipeline against it (on one host and, with
//! `--hosts`, across hosts), and the real-time options table.

use lasso_lab::bench_ipc::{IpcBench, Percentiles};

/// The options of `lasso bench ipc` besides the sizes and the table.
pub struct IpcOptions {
    /// Samples of each raw measurement.
    pub samples: usize,
    /// Spin budget of the hybrid wait, µs.
    pub spin_us: u64,
    /// Real time: spin window, µs.
    pub rt_spin_us: u64,
    /// Length of each real-time run, s of the engagement.
    pub rt_seconds: f64,
    /// `--hosts`: also across hosts.
    pub hosts: Option<String>,
}

fn row(name: &str, p: &Percentiles, ratio: Option<[f64; 2]>) {
    let ratio = ratio.map_or(String::new(), |r| format!("{:.2}×, {:.2}×", r[0], r[1]));
    println!("  {name:<52} {:>10.1} {:>10.1}   {ratio}", p.p50_us, p.p99_us);
}

fn print(b: &IpcBench, o: &IpcOptions) {
    let n = b.n_agents;
    println!("n = {n} (spin {} µs, real-time spin window {} µs)", o.spin_us, o.rt_spin_us);
    println!("  {:<52} {:>10} {:>10}   ratio (median, p99)", "", "median µs", "p99 µs");
    println!("  one host");
    row("raw round trip, 2 processes, 32 B", &b.raw_round_trip, None);
    row("raw round trip, 2 processes, 2 KiB", &b.raw_round_trip_2k, None);
    row(&format!("raw lockstep tick, 1 + {n}, 2 KiB replies (floor)"), &b.raw_lockstep_tick, None);
    row("pipeline lockstep tick (lasso run)", &b.pipeline_lockstep_tick, Some(b.lockstep_ratio));
    row("real-time latency (agents' median p50, worst p99)", &b.realtime_latency, Some(b.realtime_ratio));
    println!("  (lockstep ratio to the raw tick; real-time ratio to the raw 32 B round trip)");
    if let Some(h) = &b.hosts {
        println!(
            "  across hosts: --hosts {} ({} hosts, one iceoryx2 domain and one link each)",
            h.placement, h.hosts
        );
        row("raw round trip host 0 ↔ 1 (2 links), 32 B", &h.raw_round_trip, None);
        row("raw round trip host 0 ↔ 1 (2 links), 2 KiB", &h.raw_round_trip_2k, None);
        row(&format!("raw lockstep tick, 1 + {n}, host 0 ↔ 1 (floor)"), &h.raw_lockstep_tick, None);
        row(
            &format!("raw lockstep tick, 1 + {n} over the {} hosts", h.hosts),
            &h.raw_lockstep_tick_placed,
            None,
        );
        row("pipeline lockstep tick (lasso run --hosts)", &h.pipeline_lockstep_tick, Some(h.lockstep_ratio));
        row(
            "  the same, to the tick over the hosts",
            &h.pipeline_lockstep_tick,
            Some(h.lockstep_ratio_placed),
        );
        row(
            "real-time latency (agents' median p50, worst p99)",
            &h.realtime_latency,
            Some(h.realtime_ratio_to_one_host),
        );
        println!(
            "  (lockstep ratio to the raw tick over two hosts; real-time ratio to the one-host latency)"
        );
        let verdict = |met: bool| if met { "met" } else { "not met" };
        println!(
            "  goals: lockstep tick across hosts ≤ 2 × the raw floor: {:.2}× median, {}; real-time p99 across hosts ≤ 2 × one host: {:.2}×, {}",
            h.lockstep_ratio[0],
            verdict(h.lockstep_goal_met),
            h.realtime_ratio_to_one_host[1],
            verdict(h.realtime_goal_met)
        );
        if h.link_resends > 0 {
            println!(
                "  the lockstep run across hosts asked again {} times for what a link lost",
                h.link_resends
            );
        }
    }
}

/// `lasso bench ipc`; `table`: (load threads, seconds) of the real-time options table.
pub fn bench_ipc(
    agents: &[usize],
    o: &IpcOptions,
    table: Option<(usize, f64)>,
    json: bool,
) -> anyhow::Result<()> {
    let exe = std::env::current_exe()?;
    let spin = std::time::Duration::from_micros(o.spin_us);
    if !(o.rt_seconds.is_finite() && o.rt_seconds > 0.0) {
        anyhow::bail!("--rt-seconds {}: it must be finite and > 0", o.rt_seconds);
    }
    let mut all = Vec::new();
    for &n in agents {
        eprintln!(
            "measuring n = {n}{} …",
            o.hosts.as_deref().map_or(String::new(), |h| format!(", one host and --hosts {h}"))
        );
        let b = lasso_lab::bench_ipc::bench(
            &exe,
            n,
            o.samples,
            spin,
            o.rt_spin_us,
            o.rt_seconds,
            o.hosts.as_deref(),
        )
        .map_err(anyhow::Error::msg)?;
        if !json {
            print(&b, o);
        }
        all.push(b);
    }
    let rows = match table {
        Some((load, seconds)) => {
            eprintln!(
                "real-time options table: n = 4, {seconds} s runs, idle and with {load} busy threads …"
            );
            let rows = lasso_lab::bench_ipc::bench_rt_options(&exe, spin, o.rt_spin_us, seconds, &[0, load])
                .map_err(anyhow::Error::msg)?;
            if !json {
                println!(
                    "real-time options, n = 4 thesis, {seconds} s each (agents: median p50, worst p99 and max; misses of every process)"
                );
                println!(
                    "  {:<28} {:>5} {:>9} {:>9} {:>9} {:>7} {:>12}",
                    "options", "load", "p50 µs", "p99 µs", "max µs", "misses", "worst late µs"
                );
                for r in &rows {
                    println!(
                        "  {:<28} {:>5} {:>9.0} {:>9.0} {:>9.0} {:>7} {:>12.0}",
                        r.options, r.load_jobs, r.p50_us, r.p99_us, r.max_us, r.misses, r.worst_late_us
                    );
                }
            }
            Some(rows)
        }
        None => None,
    };
    if json {
        println!("{}", serde_json::json!({"sizes": all, "rt_options": rows}));
    }
    Ok(())
}
