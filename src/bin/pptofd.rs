//! `pptofd`: the daemon; thin: arguments, config, logging, then `pptof::daemon::run`.

use clap::Parser;
use pptof::daemon::{self, config::Config, notify::Notifier, Options};
use std::path::PathBuf;

/// The pseudo-passive time-of-flight camera daemon.
#[derive(Debug, Parser)]
#[command(name = "pptofd", version)]
struct Args {
    /// The config file.
    #[arg(long, default_value = daemon::config::DEFAULT_PATH)]
    config: PathBuf,
    /// Check a config file as a start would (its keys and values, the sweeps file and its
    /// start sweep, the socket's group) and exit: 0 if it is valid, 2 with the reason if not.
    #[arg(long, value_name = "PATH")]
    check_config: Option<PathBuf>,
    /// Print the default config, every key with its meaning, and exit.
    #[arg(long)]
    print_default_config: bool,
    /// Serve on this socket instead of the config's.
    #[arg(long)]
    socket: Option<PathBuf>,
}

fn main() {
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            std::process::exit(code);
        }
    };
    if args.print_default_config {
        print!("{}", daemon::config::DEFAULT_CONFIG);
        return;
    }
    if let Some(p) = &args.check_config {
        let checked = Config::load(p)
            .map_err(|e| e.to_string())
            .and_then(|c| daemon::check(&c).map(|()| c).map_err(|e| e.to_string()));
        match checked {
            Ok(c) => {
                match c.calibration.reference.as_ref().filter(|r| !r.exists()) {
                    Some(r) => println!(
                        "{}: ok; it starts {}",
                        p.display(),
                        daemon::calibration::uncalibrated_note(r)
                    ),
                    None => println!("{}: ok", p.display()),
                }
                return;
            }
            Err(e) => {
                eprintln!("pptofd: {e}");
                std::process::exit(2);
            }
        }
    }
    let config = match Config::load(&args.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("pptofd: {e}");
            std::process::exit(2);
        }
    };
    daemon::logging::init(&config.daemon.log_level);
    let opts = Options {
        config,
        socket: args.socket,
        notifier: Notifier::from_env(),
        signals: true,
    };
    if let Err(e) = daemon::run(opts) {
        tracing::error!("{e}");
        eprintln!("pptofd: {e}");
        std::process::exit(1);
    }
}
