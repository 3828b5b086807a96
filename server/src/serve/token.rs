//! The operator token: given (a file, an argument, the environment) or
//! drawn at random, and compared in constant time.

use anyhow::{Context, Result, anyhow};

use super::args::ServeArgs;

/// The operator token, and whether Tandem drew it (then it is printed once,
/// for the person who started the server; a given one never is).
pub struct OperatorToken {
    pub secret: String,
    pub generated: bool,
}

impl OperatorToken {
    pub fn matches(&self, given: &str) -> bool {
        token_matches(&self.secret, given)
    }
}

/// From `--operator-token-file`, `--operator-token` or
/// `TANDEM_OPERATOR_TOKEN`, else drawn at random.
pub(super) fn operator_token(args: &ServeArgs) -> Result<OperatorToken> {
    let given = match (&args.operator_token_file, &args.operator_token) {
        (Some(file), _) => {
            let text = std::fs::read_to_string(file)
                .with_context(|| format!("cannot read the operator token file {}", file.display()))?;
            Some(text.lines().next().unwrap_or("").trim().to_owned())
        }
        (None, given) => given.clone(),
    };
    match given {
        Some(secret) if secret.len() >= 8 => Ok(OperatorToken { secret, generated: false }),
        Some(_) => Err(anyhow!("the operator token must be at least 8 characters")),
        None => Ok(OperatorToken { secret: generate_token()?, generated: true }),
    }
}

/// A new random token: 16 bytes from the OS, as hex.
pub fn generate_token() -> Result<String> {
    let mut bytes = [0u8; 16];
    getrandom::fill(&mut bytes).map_err(|e| anyhow!("cannot draw a random operator token: {e}"))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Compares tokens in time independent of where they differ.
pub fn token_matches(expected: &str, given: &str) -> bool {
    let (a, b) = (expected.as_bytes(), given.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}
