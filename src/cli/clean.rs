//! `lasso clean`: remove what crashed runs left behind (run directories whose supervisor is
//! gone, and their shared-memory files, every host's included: a host's prefix starts with
//! its run's), and kill any process of such a run still alive — a host's link or a role
//! process, found by the `--run-id` on its command line (they die with their supervisor by
//! the parent-death signal; this is for what escaped it).

pub(crate) fn clean() -> anyhow::Result<()> {
    let mut removed = 0;
    let mut killed = 0;
    for e in std::fs::read_dir(std::env::temp_dir())?.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        // A remote host's run directory (`lasso host`): `lasso-<run>-h<H>`, its domain only.
        let host = lasso_processes::remote::is_host_dir(&name);
        let Some(hex) = name.strip_prefix("lasso-").map(|r| r.split('-').next().unwrap_or(r)) else {
            continue;
        };
        let Ok(run_id) = u64::from_str_radix(hex, 16) else { continue };
        let pid = std::fs::read_to_string(e.path().join("supervisor.pid"))
            .ok()
            .and_then(|p| p.trim().parse::<i32>().ok());
        // A directory without an owner yet may be a run that is starting: leave it a minute.
        let young = e
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age < std::time::Duration::from_secs(60));
        let alive = match pid {
            Some(p) => nix::sys::signal::kill(nix::unistd::Pid::from_raw(p), None).is_ok(),
            None => young,
        };
        if !alive {
            killed += kill_leftovers(hex, host.map(|(_, h)| h));
            match host {
                Some((id, h)) => lasso_processes::remote::remove_host_files(id, h, &e.path()),
                None => lasso_processes::launch::remove_run_files(run_id, &e.path()),
            }
            removed += 1;
        }
    }
    eprintln!("removed {removed} stale run(s), killed {killed} leftover process(es)");
    Ok(())
}

/// SIGKILLs every process whose command line has `--run-id HEX` (links and roles of a run
/// whose supervisor is gone), and `--host H` if `host` is given (a remote host's, whose
/// supervisor's processes may share this machine); how many.
fn kill_leftovers(hex: &str, host: Option<u32>) -> usize {
    let mut killed = 0;
    let Ok(procs) = std::fs::read_dir("/proc") else { return 0 };
    for p in procs.flatten() {
        let Ok(pid) = p.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(cmd) = std::fs::read(p.path().join("cmdline")) else { continue };
        let args: Vec<&[u8]> = cmd.split(|&c| c == 0).collect();
        let ours = args.windows(2).any(|w| w[0] == b"--run-id" && w[1].eq_ignore_ascii_case(hex.as_bytes()))
            && host.is_none_or(|h| {
                args.windows(2).any(|w| w[0] == b"--host" && w[1] == h.to_string().as_bytes())
            });
        if ours && pid != std::process::id() as i32 {
            let _ =
                nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGKILL);
            killed += 1;
        }
    }
    killed
}
