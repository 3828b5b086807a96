//! `tandem users`: the users file.

use crate::support::{self, assert_fails_clearly, tandem};

/// `add` prints a new token once and keeps only its hash, in a file its
/// owner alone reads; a name twice, a removed name and a damaged file are
/// one line each, and leave the file as it was.
#[test]
fn users_are_added_with_a_token_shown_once_and_removed() {
    let scratch = support::Scratch::new();
    let file = scratch.path().join("users.toml");
    let add = |name: &str, role: &str| tandem(&[&"users", &"add", &name, &"--role", &role, &"--users", &file]);
    let ada = add("ada", "researcher");
    assert_eq!(ada.code, 0, "{}", ada.stderr);
    let token = ada.stdout.trim_end();
    assert_eq!(ada.stdout.lines().count(), 1, "stdout is the token alone: {}", ada.stdout);
    assert!(token.len() == 64 && token.chars().all(|c| c.is_ascii_hexdigit()), "{token}");
    assert!(ada.stderr.contains("added ada (researcher)") && ada.stderr.contains("shown this once"), "{}", ada.stderr);
    let bob = add("bob", "operator");
    assert_eq!(bob.code, 0, "{}", bob.stderr);
    assert_ne!(bob.stdout, ada.stdout);
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(!text.contains(token) && !text.contains(bob.stdout.trim_end()), "no token in the file");
    assert_eq!(text.matches("token_hash = \"$argon2id$").count(), 2, "{text}");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&file).unwrap().permissions().mode() & 0o777, 0o600);
    }
    assert_fails_clearly(&add("ada", "observer"), "users.toml", &["ada is a user already"]);
    assert_eq!(add("eve", "admin").code, 2, "an unknown role is a usage error");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), text, "left as it was");

    let remove = |name: &str| tandem(&[&"users", &"remove", &name, &"--users", &file]);
    let out = remove("ada");
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(out.stderr.contains("removed ada (researcher)"), "{}", out.stderr);
    let left = std::fs::read_to_string(&file).unwrap();
    assert!(!left.contains("\"ada\"") && left.contains("\"bob\""), "{left}");
    assert_fails_clearly(&remove("ada"), "users.toml", &["ada is no user"]);
    std::fs::write(&file, "[[user]]\nname = \"bob\"\nrole = \"admin\"\ntoken_hash = \"x\"\n").unwrap();
    assert_fails_clearly(&add("cy", "observer"), "users.toml", &["user[0].role", "admin"]);
    let missing = scratch.path().join("none.toml");
    assert_fails_clearly(
        &tandem(&[&"users", &"remove", &"bob", &"--users", &missing]),
        "none.toml",
        &["does not exist"],
    );
}

/// The token `add` printed signs in as its user, and as no one else; after
/// `remove` it signs in as no one.
#[test]
fn the_printed_token_signs_in_as_its_user_only() {
    use std::io::Write;
    use std::process::{Command, Stdio};
    let scratch = support::Scratch::new();
    let file = scratch.path().join("users.toml");
    let add = |name: &str| tandem(&[&"users", &"add", &name, &"--role", &"observer", &"--users", &file]);
    let (ada, bob) = (add("ada"), add("bob"));
    let check = |name: &str, token: &str| {
        let mut child = Command::new(env!("CARGO_BIN_EXE_tandem"))
            .args(["users", "check", name, "--users"])
            .arg(&file)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        child.stdin.take().unwrap().write_all(token.as_bytes()).unwrap();
        let out = child.wait_with_output().unwrap();
        (out.status.code(), String::from_utf8(out.stdout).unwrap() + &String::from_utf8(out.stderr).unwrap())
    };
    let (code, said) = check("ada", &ada.stdout);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("ada (observer) signs in"), "{said}");
    assert_eq!(check("bob", &ada.stdout).0, Some(1), "ada's token is not bob's");
    assert_eq!(check("eve", &ada.stdout).0, Some(1));
    assert_eq!(check("bob", &bob.stdout).0, Some(0));
    assert_eq!(tandem(&[&"users", &"remove", &"ada", &"--users", &file]).code, 0);
    let (code, said) = check("ada", &ada.stdout);
    assert_eq!(code, Some(1), "{said}");
    assert!(said.contains("does not sign in as ada"), "{said}");
}
