//! Dashboard accounts and logins: the second small storage interface, kept apart from the
//! stations' so that the station logic never sees a password hash.

use rusqlite::{params, OptionalExtension};

use super::sqlite::{err, insert_audit, now};
use super::{AuditEntry, SqliteStore, StoreError};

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
}

/// Tables of this interface (created by [`SqliteStore::open`]).
pub(super) const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS users (
    name TEXT PRIMARY KEY,
    role TEXT NOT NULL CHECK (role IN ('viewer', 'therapist', 'admin')),
    password_hash TEXT NOT NULL,
    changed_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS logins (
    token_hash TEXT PRIMARY KEY,
    user TEXT NOT NULL REFERENCES users(name) ON DELETE CASCADE,
    csrf TEXT NOT NULL,
    expires REAL NOT NULL
);
";

/// A `users` row selected as `name, role, password_hash`.
fn user_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<UserRecord> {
    Ok(UserRecord {
        name: r.get(0)?,
        role: {
            let text: String = r.get(1)?;
            Role::parse(&text).ok_or_else(|| {
                rusqlite::Error::FromSqlConversionFailure(
                    1,
                    rusqlite::types::Type::Text,
                    format!("unknown role {text:?}").into(),
                )
            })?
        },
        password_hash: r.get(2)?,
    })
}

impl AccountStore for SqliteStore {
    fn user(&mut self, name: &str) -> Result<Option<UserRecord>, StoreError> {
        self.conn
            .query_row(
                "SELECT name, role, password_hash FROM users WHERE name = ?1",
                params![name],
                user_row,
            )
            .optional()
            .map_err(err)
    }

    fn users(&mut self) -> Result<Vec<UserRecord>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT name, role, password_hash FROM users ORDER BY name")
            .map_err(err)?;
        let rows = stmt.query_map([], user_row).map_err(err)?;
        rows.collect::<Result<_, _>>().map_err(err)
    }

    fn put_user(&mut self, user: &UserRecord, audit: &AuditEntry) -> Result<(), StoreError> {
        let tx = self.conn.transaction().map_err(err)?;
        tx.execute(
            "INSERT OR REPLACE INTO users (name, role, password_hash, changed_at) VALUES (?1, ?2, ?3, ?4)",
            params![user.name, user.role.as_str(), user.password_hash, now()],
        )
        .map_err(err)?;
        insert_audit(&tx, audit)?;
        tx.commit().map_err(err)
    }

    fn delete_user(&mut self, name: &str, audit: &AuditEntry) -> Result<bool, StoreError> {
        let tx = self.conn.transaction().map_err(err)?;
        tx.execute("DELETE FROM logins WHERE user = ?1", params![name])
            .map_err(err)?;
        let n = tx
            .execute("DELETE FROM users WHERE name = ?1", params![name])
            .map_err(err)?;
        if n > 0 {
            insert_audit(&tx, audit)?;
        }
        tx.commit().map_err(err)?;
        Ok(n > 0)
    }

    fn put_login(&mut self, login: &LoginRecord) -> Result<(), StoreError> {
        self.conn
            .execute("DELETE FROM logins WHERE expires < ?1", params![now()])
            .map_err(err)?;
        self.conn
            .execute(
                "INSERT INTO logins (token_hash, user, csrf, expires) VALUES (?1, ?2, ?3, ?4)",
                params![login.token_hash, login.user, login.csrf, login.expires],
            )
            .map(|_| ())
            .map_err(err)
    }

    fn login(&mut self, token_hash: &str) -> Result<Option<LoginRecord>, StoreError> {
        self.conn
            .query_row(
                "SELECT token_hash, user, csrf, expires FROM logins WHERE token_hash = ?1",
                params![token_hash],
                |r| {
                    Ok(LoginRecord {
                        token_hash: r.get(0)?,
                        user: r.get(1)?,
                        csrf: r.get(2)?,
                        expires: r.get(3)?,
                    })
                },
            )
            .optional()
            .map_err(err)
    }

    fn delete_login(&mut self, token_hash: &str) -> Result<(), StoreError> {
        self.conn
            .execute(
                "DELETE FROM logins WHERE token_hash = ?1",
                params![token_hash],
            )
            .map(|_| ())
            .map_err(err)
    }
}
