//! [`AccountStore`] on PostgreSQL: the `users`, `logins` and `login_failures` tables.

use postgres::{GenericClient, Row};

use super::{col, err, insert_audit, now, PgStore};
use crate::storage::{AccountStore, AuditEntry, LoginRecord, Role, StoreError, UserRecord};

/// A `users` row selected as `name, role, password_hash`.
fn user_row(r: &Row) -> Result<UserRecord, StoreError> {
    let role: String = col(r, 1)?;
    Ok(UserRecord {
        name: col(r, 0)?,
        role: Role::parse(&role).ok_or_else(|| StoreError(format!("unknown role {role:?}")))?,
        password_hash: col(r, 2)?,
    })
}

fn delete_expired_logins(c: &mut impl GenericClient) -> Result<(), StoreError> {
    c.execute("DELETE FROM logins WHERE expires < $1", &[&now()])
        .map(|_| ())
        .map_err(err)
}

impl AccountStore for PgStore {
    fn user(&mut self, name: &str) -> Result<Option<UserRecord>, StoreError> {
        self.run(|c, _| {
            c.query_opt(
                "SELECT name, role, password_hash FROM users WHERE name = $1",
                &[&name],
            )
            .map_err(err)?
            .map(|r| user_row(&r))
            .transpose()
        })
    }

    fn users(&mut self) -> Result<Vec<UserRecord>, StoreError> {
        self.run(|c, _| {
            c.query(
                "SELECT name, role, password_hash FROM users ORDER BY name",
                &[],
            )
            .map_err(err)?
            .iter()
            .map(user_row)
            .collect()
        })
    }

    fn put_user(&mut self, user: &UserRecord, audit: &AuditEntry) -> Result<(), StoreError> {
        self.transaction(|tx, _| {
            tx.execute(
                "INSERT INTO users (name, role, password_hash, changed_at) VALUES ($1, $2, $3, $4)
                 ON CONFLICT (name) DO UPDATE SET role = EXCLUDED.role,
                     password_hash = EXCLUDED.password_hash, changed_at = EXCLUDED.changed_at",
                &[&user.name, &user.role.as_str(), &user.password_hash, &now()],
            )
            .map_err(err)?;
            insert_audit(tx, audit)
        })
    }

    fn delete_user(&mut self, name: &str, audit: &AuditEntry) -> Result<bool, StoreError> {
        self.transaction(|tx, _| {
            tx.execute("DELETE FROM logins WHERE account = $1", &[&name])
                .map_err(err)?;
            let n = tx
                .execute("DELETE FROM users WHERE name = $1", &[&name])
                .map_err(err)?;
            if n > 0 {
                insert_audit(tx, audit)?;
            }
            Ok(n > 0)
        })
    }

    fn put_login(&mut self, login: &LoginRecord) -> Result<(), StoreError> {
        self.transaction(|tx, _| {
            delete_expired_logins(tx)?;
            tx.execute(
                "INSERT INTO logins (token_hash, account, csrf, expires) VALUES ($1, $2, $3, $4)",
                &[&login.token_hash, &login.user, &login.csrf, &login.expires],
            )
            .map(|_| ())
            .map_err(err)
        })
    }

    fn login(&mut self, token_hash: &str) -> Result<Option<LoginRecord>, StoreError> {
        self.run(|c, _| {
            c.query_opt(
                "SELECT token_hash, account, csrf, expires FROM logins WHERE token_hash = $1",
                &[&token_hash],
            )
            .map_err(err)?
            .map(|r| {
                Ok(LoginRecord {
                    token_hash: col(&r, 0)?,
                    user: col(&r, 1)?,
                    csrf: col(&r, 2)?,
                    expires: col(&r, 3)?,
                })
            })
            .transpose()
        })
    }

    fn delete_login(&mut self, token_hash: &str) -> Result<(), StoreError> {
        self.run(|c, _| {
            c.execute("DELETE FROM logins WHERE token_hash = $1", &[&token_hash])
                .map(|_| ())
                .map_err(err)
        })
    }

    fn put_login_failure(
        &mut self,
        keys: &[&str],
        at: f64,
        forget_before: f64,
    ) -> Result<(), StoreError> {
        self.transaction(|tx, _| {
            tx.execute(
                "DELETE FROM login_failures WHERE at < $1",
                &[&forget_before],
            )
            .map_err(err)?;
            for key in keys {
                tx.execute(
                    "INSERT INTO login_failures (key, at) VALUES ($1, $2)",
                    &[key, &at],
                )
                .map_err(err)?;
            }
            Ok(())
        })
    }

    fn login_failures(&mut self, since: f64) -> Result<Vec<(String, f64)>, StoreError> {
        self.run(|c, _| {
            c.query(
                "SELECT key, at FROM login_failures WHERE at >= $1 ORDER BY at, id",
                &[&since],
            )
            .map_err(err)?
            .iter()
            .map(|r| Ok((col(r, 0)?, col(r, 1)?)))
            .collect()
        })
    }
}
