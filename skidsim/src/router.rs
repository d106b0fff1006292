//! `skidsim router`: a Zenoh router linking the hosts of a run (docs/hosts.md). It runs until
//! Ctrl-C (or a signal that ends the process), on Zenoh's own runtime (or `ZENOH_RUNTIME`): with
//! the services' small one (tx handed to the rx threads) a router's link to the other router
//! stalled and Zenoh closed it after 5 s (docs/hosts.md).

use std::io::Write;
use std::process::ExitCode;

use skidsim_lockstep::router::{Router, RouterError, RouterOptions};
use skidsim_services::service::init_logging;

use crate::cli::RouterArgs;

pub fn router(args: &RouterArgs) -> ExitCode {
    init_logging();
    let options = RouterOptions {
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        credentials: args.credentials.clone(),
    };
    let router = match Router::open(&options) {
        Ok(router) => router,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(match e {
                RouterError::Config(_) => 2,
                RouterError::Open(_) => 1,
            });
        }
    };
    let (stop, stopped) = std::sync::mpsc::channel();
    if let Err(e) = ctrlc::set_handler(move || {
        let _ = stop.send(());
    }) {
        eprintln!("warning: Ctrl-C will not stop the router cleanly: {e}");
    }
    // The line a supervisor (or a test) waits for: every listener is bound.
    println!(
        "router {} listening on {}{}",
        router.zid(),
        args.listen.join(","),
        match args.connect.is_empty() {
            true => String::new(),
            false => format!(", linking to {}", args.connect.join(",")),
        }
    );
    let _ = std::io::stdout().flush();
    let _ = stopped.recv();
    router.close();
    ExitCode::SUCCESS
}
