//! `lasso bench ipc`: the iceoryx2 floor, the pipeline against it, and the real-time
//! options table.

/// `lasso bench ipc`; `table`: (load threads, seconds) of the real-time options table.
pub fn bench_ipc(
    agents: &[usize],
    samples: usize,
    spin_us: u64,
    rt_spin_us: u64,
    table: Option<(usize, f64)>,
    json: bool,
) -> anyhow::Result<()> {
    let exe = std::env::current_exe()?;
    let spin = std::time::Duration::from_micros(spin_us);
    let mut all = Vec::new();
    for &n in agents {
        eprintln!("measuring n = {n} …");
        let b =
            lasso_lab::bench_ipc::bench(&exe, n, samples, spin, rt_spin_us).map_err(anyhow::Error::msg)?;
        if !json {
            println!("n = {n} (spin {spin_us} µs, real-time spin window {rt_spin_us} µs)");
            println!("  {:<44} {:>10} {:>10}   ratio to floor (median, p99)", "", "median µs", "p99 µs");
            let row = |name: &str, p: &lasso_lab::bench_ipc::Percentiles, r: Option<[f64; 2]>| {
                let ratio = r.map_or(String::new(), |r| format!("{:.2}×, {:.2}×", r[0], r[1]));
                println!("  {name:<44} {:>10.1} {:>10.1}   {ratio}", p.p50_us, p.p99_us);
            };
            row("raw round trip, 2 processes", &b.raw_round_trip, None);
            row(&format!("raw lockstep tick, 1 + {n}, 2 KiB replies (floor)"), &b.raw_lockstep_tick, None);
            row("pipeline lockstep tick (lasso run)", &b.pipeline_lockstep_tick, Some(b.lockstep_ratio));
            row(
                "real-time latency (agents' median p50, worst p99)",
                &b.realtime_latency,
                Some(b.realtime_ratio),
            );
            println!("  (real-time ratio is to the raw round trip)");
        }
        all.push(b);
    }
    let rows = match table {
        Some((load, seconds)) => {
            eprintln!(
                "real-time options table: n = 4, {seconds} s runs, idle and with {load} busy threads …"
            );
            let rows = lasso_lab::bench_ipc::bench_rt_options(&exe, spin, rt_spin_us, seconds, &[0, load])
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
