//! `tandem users`: the users file (`crate::accounts`). `add` prints the new
//! token once, on stdout, and nothing else there, so a script can take it
//! (`TOKEN=$(tandem users add …)`); what it did goes to stderr. `check`
//! reads a token from stdin (never from the command line, where `ps` shows
//! it) and says whether it signs in.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, anyhow, bail};

use crate::accounts::{Role, Users};

#[derive(Debug, clap::Args)]
pub struct UsersArgs {
    #[command(subcommand)]
    pub command: UsersCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum UsersCommand {
    /// Add a user with a new token, created with the file if need be;
    /// prints the token, once.
    Add {
        name: String,
        /// operator (the robot and thresholds), researcher (the study, its
        /// sessions and answers, not the robot) or observer (the live view).
        #[arg(long, value_parser = role)]
        role: Role,
        #[arg(long)]
        users: PathBuf,
    },
    /// Remove a user: their token no longer signs in.
    Remove {
        name: String,
        #[arg(long)]
        users: PathBuf,
    },
    /// Check that a token (its first line on stdin) signs in as a user, as
    /// a sign-in checks it; exit code 1 when it does not.
    Check {
        name: String,
        #[arg(long)]
        users: PathBuf,
    },
}

fn role(name: &str) -> Result<Role, String> {
    name.parse().map_err(|_| "expected operator, researcher or observer".to_owned())
}

pub fn run(args: &UsersArgs, out: &mut impl Write) -> Result<()> {
    match &args.command {
        UsersCommand::Add { name, role, users: path } => {
            let mut users = Users::load(path)?;
            let token = users.add(name, *role).map_err(|e| anyhow!("{}: {e}", path.display()))?;
            users.save(path)?;
            writeln!(out, "{token}")?;
            eprintln!("added {name} ({}) to {}: the token above is shown this once", role.as_str(), path.display());
        }
        UsersCommand::Remove { name, users: path } => {
            if !path.exists() {
                return Err(anyhow!("{} does not exist", path.display()));
            }
            let mut users = Users::load(path)?;
            let removed = users.remove(name).map_err(|e| anyhow!("{}: {e}", path.display()))?;
            users.save(path)?;
            eprintln!("removed {name} ({}) from {}", removed.role.as_str(), path.display());
        }
        UsersCommand::Check { name, users: path } => {
            let users = Users::load(path)?;
            let mut token = String::new();
            std::io::stdin().read_line(&mut token).map_err(|e| anyhow!("cannot read the token from stdin: {e}"))?;
            match users.signed_in(name, token.trim()) {
                Some(user) => writeln!(out, "{name} ({}) signs in with this token", user.role.as_str())?,
                None => bail!("{}: the token does not sign in as {name}", path.display()),
            }
        }
    }
    Ok(())
}
