//! `skidsim credentials DIR`: the credentials of secured runs, for compose and for clients.

use std::process::ExitCode;

use skidsim_lockstep::access::{
    parse_participants, parse_routers, write_credentials, INJECTOR, OBSERVER,
};

use crate::cli::CredentialsArgs;

pub fn credentials(args: &CredentialsArgs) -> ExitCode {
    let participants = match parse_participants(&args.participants) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: --{e}");
            return ExitCode::from(2);
        }
    };
    let routers = match parse_routers(&args.routers, &participants) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: --{e}");
            return ExitCode::from(2);
        }
    };
    match write_credentials(&args.dir, &participants, &routers, args.days) {
        Ok(names) => {
            let dir = args.dir.display();
            println!(
                "credentials for {} in {dir}, valid {} days",
                names.join(", "),
                args.days
            );
            println!("a service uses its own folder: --credentials {dir}/<name> (or SKIDSIM_CREDENTIALS)");
            println!(
                "clients: {dir}/{INJECTOR} may inject, {dir}/{OBSERVER} may only read the run"
            );
            if !routers.is_empty() {
                println!("routers: skidsim router --credentials {dir}/<router> (docs/hosts.md)");
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}
