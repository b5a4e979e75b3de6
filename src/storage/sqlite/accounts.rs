//! The accounts' tables in SQLite.

use rusqlite::{params, OptionalExtension};

use super::{err, insert_audit, now, SqliteStore};
use crate::storage::{AccountStore, AuditEntry, LoginRecord, Role, StoreError, UserRecord};

/// Tables of this interface (created by [`SqliteStore::open`]).
pub(super) const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS users (
    name TEXT PRIMARY KEY,
    role TEXT NOT NULL CHECK (role IN ('viewer', 'therapist', 'admin')),
    password_hash TEXT NOT NULL,
    changed_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS login_failures (
    key TEXT NOT NULL,
    at REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS login_failures_at ON login_failures (at);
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

    fn put_login_failure(
        &mut self,
        keys: &[&str],
        at: f64,
        forget_before: f64,
    ) -> Result<(), StoreError> {
        let tx = self.conn.transaction().map_err(err)?;
        tx.execute(
            "DELETE FROM login_failures WHERE at < ?1",
            params![forget_before],
        )
        .map_err(err)?;
        for key in keys {
            tx.execute(
                "INSERT INTO login_failures (key, at) VALUES (?1, ?2)",
                params![key, at],
            )
            .map_err(err)?;
        }
        tx.commit().map_err(err)
    }

    fn login_failures(&mut self, since: f64) -> Result<Vec<(String, f64)>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT key, at FROM login_failures WHERE at >= ?1 ORDER BY at, rowid")
            .map_err(err)?;
        let rows = stmt
            .query_map(params![since], |r| Ok((r.get(0)?, r.get(1)?)))
            .map_err(err)?;
        rows.collect::<Result<_, _>>().map_err(err)
    }
}
