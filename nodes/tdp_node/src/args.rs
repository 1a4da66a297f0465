//! The command line every node binary takes, in one place: a config file layered over the
//! node's shipped defaults, ROS-style `-p key:=value` overrides over both, and `--check`.

use std::path::PathBuf;
use std::process::ExitCode;

/// `--config`, `-p`, `--check`: flattened into each node's own arguments.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct NodeArgs {
    /// Config file, layered over the node's shipped config/<node>.yaml: give only what
    /// differs.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// ROS-style parameter override over the config (repeatable), e.g.
    /// `-p node.use_sim_time:=true`; dotted keys name nested sections, values are YAML.
    #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
    pub params: Vec<String>,
    /// Check the config (and what it names: files, models) and exit.
    #[arg(long)]
    pub check: bool,
}

/// How every node reports a config it cannot run on: one line naming the key, exit 2.
pub fn config_error(e: impl std::fmt::Display) -> ExitCode {
    eprintln!("error: {e}");
    ExitCode::from(2)
}

/// What `--check` prints when the config is good.
pub fn config_ok(detail: &str) -> ExitCode {
    if detail.is_empty() {
        println!("config ok");
    } else {
        println!("config ok; {detail}");
    }
    ExitCode::SUCCESS
}
