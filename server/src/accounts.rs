//! Named people: the users file (`--users FILE`, TOML), with each user's
//! name, role and the hash of their token. `tandem users add` and `remove`
//! (commands/users.rs) write it; the server will read it.
//!
//! Conventions, pinned here:
//! - Three roles: `operator` (the robot and thresholds), `researcher` (the
//!   study, sessions, reports and answers, not the robot), `observer` (the
//!   live view only).
//! - A token is 32 random bytes as 64 hex digits, shown once, when it is
//!   made. The file keeps only its Argon2id hash as a PHC string
//!   (`$argon2id$v=19$m=…,t=…,p=…$salt$hash`), each with its own 16-byte
//!   salt, so a stolen file gives no token. The parameters are in the
//!   string: a file hashed with other costs still verifies.
//! - Costs, [`HASH_PARAMS`]: 64 MiB, one pass, one lane. On the 2-core
//!   development machines a hash took 57 ms in a release build (40 ms at
//!   46 MiB, 22 ms at 19 MiB with two passes, OWASP's floor). Memory is
//!   what makes a guess dear on a GPU; each sign-in holds 64 MiB while it
//!   hashes, so the server must bound how many hash at once.
//! - A name is 1 to 64 of letters, digits, `.`, `-`, `_` and `@`, unique
//!   in the file: the audit names people by it. A sign-in gives the name
//!   and the token, so one hash is checked, whoever signs in; an unknown
//!   name checks a dummy hash of the same costs, and takes as long.
//! - The file is written whole and renamed over the old one, readable by
//!   its owner only (`record::replace_whole`): a reader sees the old file
//!   or the new, never half of one. A file that does not parse is
//!   an error naming the line and the field, and is left as it is.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::{Algorithm, Argon2, Params, Version};
use serde::{Deserialize, Serialize};

/// What a user may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::IntoStaticStr, strum::EnumString)]
#[serde(rename_all = "kebab-case")]
#[strum(serialize_all = "kebab-case")]
pub enum Role {
    /// The robot and the thresholds.
    Operator,
    /// The study, sessions, reports and answers; not the robot.
    Researcher,
    /// The live view only.
    Observer,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// One user of the file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct User {
    pub name: String,
    pub role: Role,
    /// The token's Argon2id hash, a PHC string.
    pub token_hash: String,
}

/// The users file.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Users {
    #[serde(rename = "user", default)]
    pub users: Vec<User>,
}

/// Argon2id's costs for new hashes (see the module doc): memory in KiB,
/// passes, lanes.
pub const HASH_PARAMS: (u32, u32, u32) = (64 * 1024, 1, 1);

const HEADER: &str = "# Tandem's users (`tandem users add` / `remove`). Each token is kept as its\n\
                      # Argon2id hash only: a lost token is replaced, never read back.\n\n";

fn hasher() -> Argon2<'static> {
    let (memory_kib, passes, lanes) = HASH_PARAMS;
    let params = Params::new(memory_kib, passes, lanes, None).expect("HASH_PARAMS are valid Argon2 parameters");
    Argon2::new(Algorithm::Argon2id, Version::V0x13, params)
}

/// A new token: 32 random bytes as 64 hex digits.
pub fn new_token() -> Result<String> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).map_err(|e| anyhow!("cannot draw a random token: {e}"))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// `token`'s hash, salted afresh.
pub fn hash_token(token: &str) -> Result<String> {
    let mut salt = [0u8; 16];
    getrandom::fill(&mut salt).map_err(|e| anyhow!("cannot draw a random salt: {e}"))?;
    let salt = SaltString::encode_b64(&salt).map_err(|e| anyhow!("cannot encode the salt: {e}"))?;
    let hash = hasher().hash_password(token.as_bytes(), &salt).map_err(|e| anyhow!("cannot hash the token: {e}"))?;
    Ok(hash.to_string())
}

/// Whether `token` is the one `hash` was made from (a hash that does not
/// parse matches nothing).
pub fn token_matches(hash: &str, token: &str) -> bool {
    PasswordHash::new(hash).is_ok_and(|parsed| Argon2::default().verify_password(token.as_bytes(), &parsed).is_ok())
}

/// A hash no token matches, made with [`HASH_PARAMS`] (checked against
/// them in the tests), for [`Users::signed_in`] to spend an unknown
/// name's time on.
fn unknown_user_hash() -> &'static str {
    "$argon2id$v=19$m=65536,t=1,p=1$AAAAAAAAAAAAAAAAAAAAAA$AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA"
}

fn name_ok(name: &str) -> bool {
    (1..=64).contains(&name.len()) && name.chars().all(|c| c.is_ascii_alphanumeric() || ".-_@".contains(c))
}

impl Users {
    /// The file's users, checked; a missing file is no users.
    pub fn load(path: &Path) -> Result<Users> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Users::default()),
            Err(e) => return Err(anyhow!("cannot read {}: {e}", path.display())),
        };
        Users::parse(&text).map_err(|e| anyhow!("{}{e}", path.display()))
    }

    /// The users in `text`, checked; an error starts with `:line:column: `
    /// when the parser gives a place, else `: `.
    pub fn parse(text: &str) -> Result<Users> {
        let users: Users = crate::config::parse_toml_fields(text)?;
        for (i, user) in users.users.iter().enumerate() {
            if !name_ok(&user.name) {
                bail!(": user[{i}].name: must be 1 to 64 letters, digits, '.', '-', '_' or '@'");
            }
            if users.users[..i].iter().any(|u| u.name == user.name) {
                bail!(": user[{i}].name: {} is in the file twice", user.name);
            }
            if PasswordHash::new(&user.token_hash).is_err() {
                bail!(": user[{i}].token_hash: is no PHC hash string (make a new one with `tandem users add`)");
            }
        }
        Ok(users)
    }

    /// The user `name`, if `token` is theirs. One hash is checked either
    /// way: an unknown name costs the same time as a wrong token, so the
    /// time does not tell who has an account.
    pub fn signed_in(&self, name: &str, token: &str) -> Option<&User> {
        match self.users.iter().find(|u| u.name == name) {
            Some(user) => token_matches(&user.token_hash, token).then_some(user),
            None => {
                let _same_time = token_matches(unknown_user_hash(), token);
                None
            }
        }
    }

    /// Adds `name` with a new token, which it returns; a name already in
    /// the file is refused.
    pub fn add(&mut self, name: &str, role: Role) -> Result<String> {
        if !name_ok(name) {
            bail!("the name \"{name}\" must be 1 to 64 letters, digits, '.', '-', '_' or '@'");
        }
        if self.users.iter().any(|u| u.name == name) {
            bail!("{name} is a user already: remove them first to give them a new token or role");
        }
        let token = new_token()?;
        self.users.push(User { name: name.to_owned(), role, token_hash: hash_token(&token)? });
        Ok(token)
    }

    /// Removes `name`; one not in the file is an error.
    pub fn remove(&mut self, name: &str) -> Result<User> {
        let at =
            self.users.iter().position(|u| u.name == name).ok_or_else(|| anyhow!("{name} is no user of the file"))?;
        Ok(self.users.remove(at))
    }

    /// Writes the file whole, atomically, readable by its owner only.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = format!("{HEADER}{}", toml::to_string(self).context("cannot write the users as TOML")?);
        crate::record::replace_whole(path, text.as_bytes(), true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_matches_its_own_hash_only() {
        let token = new_token().unwrap();
        assert_eq!(token.len(), 64);
        assert!(token.chars().all(|c| c.is_ascii_hexdigit()));
        let hash = hash_token(&token).unwrap();
        assert!(!hash.contains(&token));
        assert!(token_matches(&hash, &token));
        assert!(!token_matches(&hash, &new_token().unwrap()));
        assert!(!token_matches("not a hash", &token));
        assert_ne!(hash_token(&token).unwrap(), hash, "each hash has its own salt");
        let (memory_kib, passes, lanes) = HASH_PARAMS;
        let costs = format!("$argon2id$v=19$m={memory_kib},t={passes},p={lanes}$");
        assert!(
            hash.starts_with(&costs) && unknown_user_hash().starts_with(&costs),
            "an unknown name costs a real hash"
        );
        assert!(PasswordHash::new(unknown_user_hash()).is_ok() && !token_matches(unknown_user_hash(), &token));
    }

    #[test]
    fn users_are_added_found_by_token_removed_and_written_owner_only() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("users.toml");
        let mut users = Users::load(&path).unwrap();
        let ada = users.add("ada", Role::Researcher).unwrap();
        let bob = users.add("bob@lab", Role::Operator).unwrap();
        assert!(users.add("ada", Role::Observer).unwrap_err().to_string().contains("ada is a user already"));
        assert!(users.add("a b", Role::Observer).is_err());
        users.save(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(!text.contains(&ada) && !text.contains(&bob), "no token is written");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        }
        let read = Users::load(&path).unwrap();
        assert_eq!(read, users);
        assert_eq!(read.signed_in("ada", &ada).map(|u| (u.name.as_str(), u.role)), Some(("ada", Role::Researcher)));
        assert_eq!(read.signed_in("bob@lab", &bob).map(|u| u.role), Some(Role::Operator));
        assert!(read.signed_in("ada", &bob).is_none(), "a token is its own user's only");
        assert!(read.signed_in("eve", &ada).is_none());
        let mut fewer = read.clone();
        assert_eq!(fewer.remove("ada").unwrap().name, "ada");
        assert!(fewer.remove("ada").unwrap_err().to_string().contains("no user"));
        fewer.save(&path).unwrap();
        let left = Users::load(&path).unwrap();
        assert!(left.signed_in("ada", &ada).is_none() && left.signed_in("bob@lab", &bob).is_some());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file is left");
    }

    #[test]
    fn a_damaged_file_is_one_line_naming_the_field_and_is_left_as_it_is() {
        let mut users = Users::default();
        users.add("ada", Role::Researcher).unwrap();
        let text = toml::to_string(&users).unwrap();
        let e = Users::parse(&text.replace("researcher", "admin")).unwrap_err().to_string();
        assert!(e.contains("user[0].role") && e.contains("admin") && !e.contains('\n'), "{e}");
        let e = Users::parse(&text.replace("$argon2id$", "$md5$x")).unwrap_err().to_string();
        assert!(e.starts_with(": user[0].token_hash: "), "{e}");
        let twice = format!("{text}\n{text}");
        let e = Users::parse(&twice).unwrap_err().to_string();
        assert!(e.contains("user[1].name: ada is in the file twice"), "{e}");
        let e = Users::parse(&text.replace("role", "rolle")).unwrap_err().to_string();
        assert!(e.contains("rolle"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("users.toml");
        std::fs::write(&path, "[[user]\n").unwrap();
        let e = Users::load(&path).unwrap_err().to_string();
        assert!(e.starts_with(&path.display().to_string()) && !e.contains('\n'), "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "[[user]\n");
    }
}
