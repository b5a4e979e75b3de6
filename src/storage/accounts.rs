//! Dashboard accounts and logins: the second small storage interface, kept apart from the
//! stations' so that the station logic never sees a password hash.

use super::{AuditEntry, StoreError};

/// What an account may do.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Sees every page; changes nothing.
    Viewer,
    /// Also pauses, resumes, halts, resets, switches law and overrides limits.
    Therapist,
    /// Also manages accounts.
    Admin,
}

impl Role {
    /// `viewer`, `therapist` or `admin`.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Therapist => "therapist",
            Role::Admin => "admin",
        }
    }

    /// Parses `viewer`, `therapist` or `admin`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "viewer" => Some(Role::Viewer),
            "therapist" => Some(Role::Therapist),
            "admin" => Some(Role::Admin),
            _ => None,
        }
    }

    /// May act on stations (therapists and admins).
    pub fn can_act(self) -> bool {
        self >= Role::Therapist
    }
}

/// An account as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct UserRecord {
    /// Login name.
    pub name: String,
    /// Its role.
    pub role: Role,
    /// Argon2id hash in PHC string format (never the password).
    pub password_hash: String,
}

/// A dashboard login as stored: the token itself is never stored, only its SHA-256.
#[derive(Debug, Clone, PartialEq)]
pub struct LoginRecord {
    /// Hex SHA-256 of the session cookie's token.
    pub token_hash: String,
    /// Account name.
    pub user: String,
    /// The CSRF token bound to this login.
    pub csrf: String,
    /// Unix time [s] after which the login is invalid.
    pub expires: f64,
}

/// Storage of accounts and logins.
pub trait AccountStore: Send {
    /// One account.
    fn user(&mut self, name: &str) -> Result<Option<UserRecord>, StoreError>;
    /// Every account, by name.
    fn users(&mut self) -> Result<Vec<UserRecord>, StoreError>;
    /// Creates or replaces an account and audits it, all or nothing.
    fn put_user(&mut self, user: &UserRecord, audit: &AuditEntry) -> Result<(), StoreError>;
    /// Deletes an account and its logins and audits it; `false` if there was none.
    fn delete_user(&mut self, name: &str, audit: &AuditEntry) -> Result<bool, StoreError>;
    /// Stores a login.
    fn put_login(&mut self, login: &LoginRecord) -> Result<(), StoreError>;
    /// A login by its token hash (expired ones included; the caller checks `expires`).
    fn login(&mut self, token_hash: &str) -> Result<Option<LoginRecord>, StoreError>;
    /// Ends a login.
    fn delete_login(&mut self, token_hash: &str) -> Result<(), StoreError>;
    /// Records a failed login for every key (an account name, a client address) at Unix time
    /// `at` [s], forgetting failures older than `forget_before`.
    fn put_login_failure(
        &mut self,
        keys: &[&str],
        at: f64,
        forget_before: f64,
    ) -> Result<(), StoreError>;
    /// Failed logins since Unix time `since` [s]: (key, time), oldest first.
    fn login_failures(&mut self, since: f64) -> Result<Vec<(String, f64)>, StoreError>;
}
