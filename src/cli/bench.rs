//! `lasso bench ipc|guidance`: which benchmark, and its flags.

// The flags of `lasso bench` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug)]
pub(crate) struct BenchArgs {
    /// What to benchmark: `ipc` or `guidance`.
    pub(crate) what: BenchWhat,
    /// Swarm sizes (repeatable).
    #[arg(long = "agents", num_args = 1.., default_values_t = vec![4usize, 16])]
    pub(crate) agents: Vec<usize>,
    /// Samples of each raw measurement.
    #[arg(long, default_value_t = 5000)]
    pub(crate) samples: usize,
    /// Spin budget of the hybrid wait, µs.
    #[arg(long, default_value_t = 50)]
    pub(crate) spin_us: u64,
    /// Real time: spin window, µs.
    #[arg(long, default_value_t = 1000)]
    pub(crate) rt_spin_us: u64,
    /// Also run the real-time options table (n = 4 thesis, each of default,
    /// --rt-priority 10, --cpu-affinity 1, --mlock and --rt-priority 10 --mlock), idle
    /// and beside --load busy threads: p50, p99, max, misses per row.
    #[arg(long)]
    pub(crate) rt_options: bool,
    /// Busy threads beside the swarm in the loaded half of the options table.
    #[arg(long, default_value_t = 2)]
    pub(crate) load: usize,
    /// Length of each real-time run (the pipeline's and the options table's), s of the
    /// engagement.
    #[arg(long, default_value_t = 5.0)]
    pub(crate) rt_seconds: f64,
    /// Also measure across hosts (issue 13): `per-agent` or groups as `lasso run --hosts`
    /// takes them. In the same run: the raw floor of iceoryx2 → link → zenoh → link →
    /// iceoryx2 (round trips between hosts 0 and 1; the 1 + n tick over the placement's
    /// hosts), and the pipeline across hosts in lockstep and real time, with the ratios of
    /// issue 13's goals.
    #[arg(long, value_name = "PLACEMENT")]
    pub(crate) hosts: Option<String>,
    /// Print one JSON object on stdout: {"sizes": [...], "rt_options": [...] | null}.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum BenchWhat {
    /// iceoryx2 floor vs the pipeline: round trip, lockstep tick, real-time latency.
    Ipc,
    /// One guidance step, structured solver against the SVD, over random formations.
    Guidance,
}

/// `lasso bench ipc` or `lasso bench guidance`.
pub(crate) fn run(a: &BenchArgs) -> anyhow::Result<()> {
    match a.what {
        BenchWhat::Ipc => {
            let table = a.rt_options.then_some((a.load, a.rt_seconds));
            let opts = super::bench_ipc::IpcOptions {
                samples: a.samples,
                spin_us: a.spin_us,
                rt_spin_us: a.rt_spin_us,
                rt_seconds: a.rt_seconds,
                hosts: a.hosts.clone(),
            };
            super::bench_ipc::bench_ipc(&a.agents, &opts, table, a.json)
        }
        BenchWhat::Guidance => super::bench_guidance::run(&a.agents, a.json),
    }
}
