//! Dashboard accounts: roles, Argon2id password hashes, logins with a CSRF token each, and
//! the rate limit on failed logins. Knows nothing of HTTP; storage is reached through
//! [`AccountStore`].

mod limiter;

pub use limiter::{LoginLimiter, MAX_FAILURES, WINDOW};

use std::time::{SystemTime, UNIX_EPOCH};

use argon2::password_hash::{PasswordHash, PasswordHasher, SaltString};
use argon2::{Argon2, PasswordVerifier};
use rand::RngCore;
use sha2::{Digest, Sha256};
use thiserror::Error;

pub use crate::storage::Role;
use crate::storage::{AccountStore, AuditAction, AuditEntry, LoginRecord, StoreError, UserRecord};

/// Shortest accepted password (characters).
pub const MIN_PASSWORD: usize = 10;
/// Longest accepted password (characters): far beyond any passphrase, and it bounds the work
/// of a login attempt (Argon2 hashes every byte it is given; a megabyte password per request
/// would be a denial of service). Longer ones are refused without being hashed.
pub const MAX_PASSWORD: usize = 256;
/// How long a login lasts [s] (one clinic shift).
pub const LOGIN_SECONDS: f64 = 8.0 * 3600.0;

/// Why an account operation failed.
#[derive(Debug, Error)]
pub enum AccountError {
    /// The name is not 1-32 characters of `[a-z0-9._-]`.
    #[error("a user name is 1-32 characters of [a-z0-9._-], got {0:?}")]
    BadName(String),
    /// The password is too short.
    #[error("a password has at least {MIN_PASSWORD} characters")]
    WeakPassword,
    /// The password is longer than [`MAX_PASSWORD`] characters (it was not hashed).
    #[error("a password has at most {MAX_PASSWORD} characters")]
    LongPassword,
    /// Hashing failed.
    #[error("password hashing: {0}")]
    Hash(String),
    /// Name or password wrong (deliberately not saying which).
    #[error("wrong user name or password")]
    BadCredentials,
    /// The change would leave no admin: the last admin keeps the role and the account.
    #[error("{0} is the last admin: make another account admin first")]
    LastAdmin(String),
    /// Storage failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// Refuses a change that takes the role `admin` from `name` (a new role, or `None`: the
/// account deleted) when it is the last account holding it, so some admin always remains to
/// manage accounts and read the whole audit trail.
fn keeps_an_admin(
    store: &mut dyn AccountStore,
    name: &str,
    role: Option<Role>,
) -> Result<(), AccountError> {
    if role == Some(Role::Admin) {
        return Ok(());
    }
    let users = store.users()?;
    let is_admin = |u: &UserRecord| u.role == Role::Admin;
    let losing = users.iter().any(|u| u.name == name && is_admin(u));
    if losing && users.iter().filter(|u| is_admin(u)).count() == 1 {
        return Err(AccountError::LastAdmin(name.to_string()));
    }
    Ok(())
}

/// A logged-in account.
#[derive(Debug, Clone, PartialEq)]
pub struct Login {
    /// Account name.
    pub user: String,
    /// Its role (read at every request, so a changed role applies at once).
    pub role: Role,
    /// The CSRF token every state-changing request must carry.
    pub csrf: String,
}

/// Unix time [s].
pub fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// `N` bytes from `rand`'s thread generator (ChaCha12 seeded and reseeded from the operating
/// system: a cryptographically secure generator).
fn random_bytes<const N: usize>() -> [u8; N] {
    let mut bytes = [0u8; N];
    rand::rng().fill_bytes(&mut bytes);
    bytes
}

/// 32 random bytes as hex: cookie and CSRF tokens.
pub fn random_token() -> String {
    hex(&random_bytes::<32>())
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of a token, as hex: what the database keeps instead of the token.
pub fn token_hash(token: &str) -> String {
    hex(&Sha256::digest(token.as_bytes()))
}

fn check_name(name: &str) -> Result<(), AccountError> {
    let ok = !name.is_empty()
        && name.len() <= 32
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b"._-".contains(&b));
    if ok {
        Ok(())
    } else {
        Err(AccountError::BadName(name.to_string()))
    }
}

/// Refuses a password longer than [`MAX_PASSWORD`] characters (counted only up to one past
/// the limit, so a huge one costs no more than a long one).
fn check_not_too_long(password: &str) -> Result<(), AccountError> {
    if password.chars().nth(MAX_PASSWORD).is_some() {
        Err(AccountError::LongPassword)
    } else {
        Ok(())
    }
}

/// Argon2id hash (PHC string, random salt) of a password of [`MIN_PASSWORD`] to
/// [`MAX_PASSWORD`] characters.
pub fn hash_password(password: &str) -> Result<String, AccountError> {
    check_not_too_long(password)?;
    if password.chars().count() < MIN_PASSWORD {
        return Err(AccountError::WeakPassword);
    }
    let salt = SaltString::encode_b64(&random_bytes::<16>())
        .map_err(|e| AccountError::Hash(e.to_string()))?;
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| AccountError::Hash(e.to_string()))
}

fn verify(password: &str, hash: &str) -> bool {
    PasswordHash::new(hash)
        .map(|h| {
            Argon2::default()
                .verify_password(password.as_bytes(), &h)
                .is_ok()
        })
        .unwrap_or(false)
}

/// Creates or replaces an account (audited as done by `by`); the last admin keeps the role
/// ([`AccountError::LastAdmin`]).
pub fn add_user(
    store: &mut dyn AccountStore,
    name: &str,
    role: Role,
    password: &str,
    by: &str,
) -> Result<(), AccountError> {
    check_name(name)?;
    keeps_an_admin(store, name, Some(role))?;
    let password_hash = hash_password(password)?;
    let old = store.user(name)?.map_or("none", |u| u.role.as_str());
    store.put_user(
        &UserRecord {
            name: name.to_string(),
            role,
            password_hash,
        },
        &AuditEntry::new(
            by,
            "",
            AuditAction::UserAdd,
            format!("{name}: {old}"),
            format!("{name}: {}", role.as_str()),
        ),
    )?;
    Ok(())
}

/// Deletes an account and ends its logins (audited); `false` if there was none. The last
/// admin is not deleted ([`AccountError::LastAdmin`]).
pub fn delete_user(
    store: &mut dyn AccountStore,
    name: &str,
    by: &str,
) -> Result<bool, AccountError> {
    keeps_an_admin(store, name, None)?;
    let old = store.user(name)?.map_or("", |u| u.role.as_str());
    Ok(store.delete_user(
        name,
        &AuditEntry::new(
            by,
            "",
            AuditAction::UserDelete,
            format!("{name}: {old}"),
            "none".into(),
        ),
    )?)
}

/// Checks a password and starts a login; returns the cookie token and the login. An unknown
/// name costs the same hash computation as a wrong password; a password longer than
/// [`MAX_PASSWORD`] is refused ([`AccountError::LongPassword`]) before the account is looked
/// up or anything is hashed (no account can have one, and it says nothing about the name).
pub fn log_in(
    store: &mut dyn AccountStore,
    name: &str,
    password: &str,
) -> Result<(String, Login), AccountError> {
    check_not_too_long(password)?;
    let user = store.user(name)?;
    let hash = user.as_ref().map(|u| u.password_hash.as_str());
    let ok = match hash {
        Some(h) => verify(password, h),
        None => {
            // same work as a real check, so timing does not tell which names exist
            let _ = verify(password, dummy_hash());
            false
        }
    };
    let (Some(user), true) = (user, ok) else {
        return Err(AccountError::BadCredentials);
    };
    let role = user.role;
    let token = random_token();
    let csrf = random_token();
    store.put_login(&LoginRecord {
        token_hash: token_hash(&token),
        user: user.name.clone(),
        csrf: csrf.clone(),
        expires: now() + LOGIN_SECONDS,
    })?;
    Ok((
        token,
        Login {
            user: user.name,
            role,
            csrf,
        },
    ))
}

/// The login of a cookie token, if it exists, has not expired and its account still does.
pub fn login_of(store: &mut dyn AccountStore, token: &str) -> Result<Option<Login>, StoreError> {
    let Some(l) = store.login(&token_hash(token))? else {
        return Ok(None);
    };
    if l.expires < now() {
        store.delete_login(&l.token_hash)?;
        return Ok(None);
    }
    let Some(user) = store.user(&l.user)? else {
        return Ok(None);
    };
    Ok(Some(Login {
        user: user.name,
        role: user.role,
        csrf: l.csrf,
    }))
}

/// Ends the login of a cookie token.
pub fn log_out(store: &mut dyn AccountStore, token: &str) -> Result<(), StoreError> {
    store.delete_login(&token_hash(token))
}

/// Argon2id hash of a random password, verified against when the name is unknown.
fn dummy_hash() -> &'static str {
    static HASH: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    HASH.get_or_init(|| hash_password(&random_token()).unwrap_or_default())
}
