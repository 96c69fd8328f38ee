//! `posebridge keys …`: key management from the command line.

use std::path::PathBuf;

use super::keys::{append, new_key, KeysError};
use super::scope::parse_list;

/// `posebridge keys`.
#[derive(clap::Subcommand, Debug)]
pub enum KeysCommand {
    /// Make a key: prints its token once on stdout and appends its id, scopes and a
    /// SHA-256 of the secret (never the secret) to the keys file.
    Create {
        /// The keys file (`auth.keys_file`); created with mode 0600 if missing.
        #[arg(long)]
        file: PathBuf,
        /// The key's id: 1-64 of A-Z a-z 0-9 _ - (named in logs and metrics).
        #[arg(long)]
        id: String,
        /// Comma-separated: infer, teleop:ROBOT_ID, teleop:*, estop, admin.
        #[arg(long)]
        scopes: String,
    },
}

impl KeysCommand {
    /// Runs the command; the token is the only thing written to stdout.
    pub fn run(&self) -> Result<(), KeysError> {
        match self {
            KeysCommand::Create { file, id, scopes } => {
                let scopes = parse_list(scopes)?;
                let (record, token) = new_key(id, &scopes)?;
                append(file, &record)?;
                println!("{token}");
                eprintln!(
                    "key {id:?} with scopes [{}] appended to {}; the token above is not stored anywhere",
                    record.scopes.join(", "),
                    file.display()
                );
                Ok(())
            }
        }
    }
}
