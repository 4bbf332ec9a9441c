//! `lasso clean`: remove what crashed runs left behind (run directories whose supervisor is
//! gone, and their shared-memory files).

pub(crate) fn clean() -> anyhow::Result<()> {
    let mut removed = 0;
    for e in std::fs::read_dir(std::env::temp_dir())?.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(hex) = name.strip_prefix("lasso-") else { continue };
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
            lasso_processes::launch::remove_run_files(run_id, &e.path());
            removed += 1;
        }
    }
    eprintln!("removed {removed} stale run(s)");
    Ok(())
}
