//! Shutdown signals: Ctrl-C (SIGINT) everywhere and SIGTERM on Unix (what `kill`,
//! systemd and container runtimes send), so that every command that writes a log finishes
//! it on either.

/// Waits for SIGINT or SIGTERM; returns the signal's name.
pub async fn shutdown() -> std::io::Result<&'static str> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = signal(SignalKind::terminate())?;
        tokio::select! {
            r = tokio::signal::ctrl_c() => r.map(|()| "SIGINT"),
            _ = term.recv() => Ok("SIGTERM"),
        }
    }
    #[cfg(not(unix))]
    {
        tokio::signal::ctrl_c().await.map(|()| "Ctrl-C")
    }
}

/// A flag that turns true at the first SIGINT or SIGTERM, for a command's main loop to
/// stop at and finish its output (the watcher runs on a thread of its own, so synchronous
/// commands use it too). A second signal ends the process at once (exit status 130).
pub fn stop_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let flag = std::sync::Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    let watcher = std::thread::Builder::new()
        .name("shoal-signals".into())
        .spawn(move || {
            let Ok(rt) = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            else {
                return;
            };
            if let Ok(signal) = rt.block_on(shutdown()) {
                tracing::warn!("{signal}: stopping early, finishing the output (again to abort)");
                set.store(true, Ordering::Relaxed);
                if rt.block_on(shutdown()).is_ok() {
                    std::process::exit(130);
                }
            }
        });
    if let Err(e) = watcher {
        tracing::warn!("no shutdown-signal watcher: {e}");
    }
    flag
}
