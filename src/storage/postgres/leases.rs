//! [`LeaseStore`] on PostgreSQL: the `leases` and `layout` tables, on a connection of their
//! own so that renewals never queue behind the stations' commits. Times are the database's
//! clock (`clock_timestamp()`), so the instances' clocks need not agree.

use std::time::Duration;

use postgres::Client;

use super::{col, err, Connection, PgSettings};
use crate::storage::{Fence, Lease, LeaseStore, StoreError};

/// The database's clock, Unix seconds.
const NOW: &str = "EXTRACT(EPOCH FROM clock_timestamp())::FLOAT8";

/// The lease keeper's connection and the fence it grants into.
pub struct PgLeases {
    connection: Connection,
    fence: Fence,
}

impl PgLeases {
    /// Connects (the schema is the store's: open a [`super::PgStore`] first).
    pub fn open(settings: &PgSettings, fence: Fence) -> Result<Self, StoreError> {
        Ok(Self {
            connection: Connection::open(settings)?,
            fence,
        })
    }

    /// The fence this keeper grants into.
    pub fn fence(&self) -> &Fence {
        &self.fence
    }

    fn run<T>(
        &mut self,
        f: impl FnOnce(&mut Client, &Fence) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        let fence = &self.fence;
        self.connection.run(|client| f(client, fence))
    }
}

impl LeaseStore for PgLeases {
    fn acquire(&mut self, station: &str, ttl: Duration) -> Result<Option<i64>, StoreError> {
        let ttl = ttl.as_secs_f64();
        self.run(|c, fence| {
            let sql = format!(
                "INSERT INTO leases (station, owner, epoch, expires_at) VALUES ($1, $2, 1, {NOW} + $3)
                 ON CONFLICT (station) DO UPDATE
                 SET owner = EXCLUDED.owner, epoch = leases.epoch + 1,
                     expires_at = EXCLUDED.expires_at
                 WHERE leases.owner IS NULL OR leases.expires_at < {NOW}
                     OR leases.owner = $2
                 RETURNING epoch"
            );
            let row = c
                .query_opt(&sql, &[&station, &fence.instance(), &ttl])
                .map_err(err)?;
            let Some(row) = row else {
                return Ok(None);
            };
            let epoch: i64 = col(&row, 0)?;
            fence.grant(station, epoch);
            Ok(Some(epoch))
        })
    }

    fn renew(&mut self, ttl: Duration) -> Result<Vec<String>, StoreError> {
        let ttl = ttl.as_secs_f64();
        self.run(|c, fence| {
            let held = fence.held();
            if held.is_empty() {
                return Ok(Vec::new());
            }
            let stations: Vec<&str> = held.keys().map(String::as_str).collect();
            let epochs: Vec<i64> = held.values().copied().collect();
            let sql = format!(
                "UPDATE leases l SET expires_at = {NOW} + $1
                 FROM unnest($3::TEXT[], $4::INT8[]) AS h(station, epoch)
                 WHERE l.station = h.station AND l.epoch = h.epoch AND l.owner = $2
                 RETURNING l.station"
            );
            let rows = c
                .query(&sql, &[&ttl, &fence.instance(), &stations, &epochs])
                .map_err(err)?;
            let kept: Vec<String> = rows.iter().map(|r| col(r, 0)).collect::<Result<_, _>>()?;
            let lost: Vec<String> = held.into_keys().filter(|s| !kept.contains(s)).collect();
            for s in &lost {
                fence.drop_station(s);
            }
            Ok(lost)
        })
    }

    fn release(&mut self, station: &str) -> Result<(), StoreError> {
        self.run(|c, fence| {
            let Some(epoch) = fence.epoch(station) else {
                return Ok(());
            };
            fence.drop_station(station);
            c.execute(
                "UPDATE leases SET owner = NULL, expires_at = 0
                 WHERE station = $1 AND owner = $2 AND epoch = $3",
                &[&station, &fence.instance(), &epoch],
            )
            .map(|_| ())
            .map_err(err)
        })
    }

    fn leases(&mut self) -> Result<Vec<Lease>, StoreError> {
        self.run(|c, _| {
            let sql = format!(
                "SELECT l.station, l.owner, l.epoch, l.expires_at - {NOW}, i.dashboard
                 FROM leases l LEFT JOIN instances i ON i.instance = l.owner
                 ORDER BY l.station"
            );
            c.query(&sql, &[])
                .map_err(err)?
                .iter()
                .map(|r| {
                    Ok(Lease {
                        station: col(r, 0)?,
                        owner: col(r, 1)?,
                        epoch: col(r, 2)?,
                        expires_in: col(r, 3)?,
                        dashboard: col(r, 4)?,
                    })
                })
                .collect()
        })
    }

    fn announce(&mut self, dashboard: Option<&str>) -> Result<(), StoreError> {
        self.run(|c, fence| {
            let sql = format!(
                "INSERT INTO instances (instance, dashboard, seen_at) VALUES ($1, $2, {NOW})
                 ON CONFLICT (instance) DO UPDATE
                 SET dashboard = EXCLUDED.dashboard, seen_at = EXCLUDED.seen_at"
            );
            c.execute(&sql, &[&fence.instance(), &dashboard])
                .map(|_| ())
                .map_err(err)
        })
    }

    fn claim_layout(&mut self, layout: &str) -> Result<(), StoreError> {
        self.run(|c, fence| {
            let me = fence.instance();
            let mut tx = c.transaction().map_err(err)?;
            let stored = tx
                .query_opt("SELECT layout FROM layout WHERE id = 1 FOR UPDATE", &[])
                .map_err(err)?;
            match stored {
                Some(row) if col::<String>(&row, 0)? == layout => return Ok(()),
                Some(_) => {
                    let sql = format!(
                        "SELECT owner FROM leases WHERE owner IS NOT NULL AND owner <> $1
                         AND expires_at > {NOW} LIMIT 1"
                    );
                    if let Some(other) = tx.query_opt(&sql, &[&me]).map_err(err)? {
                        let other: String = col(&other, 0)?;
                        return Err(StoreError(format!(
                            "instance {other:?} serves a different station list or device limits \
                             on this database; all instances sharing a database must be \
                             configured alike (stop them all to change the layout)"
                        )));
                    }
                    tx.execute(
                        &format!("UPDATE layout SET layout = $1, by = $2, at = {NOW} WHERE id = 1"),
                        &[&layout, &me],
                    )
                    .map_err(err)?;
                }
                None => {
                    tx.execute(
                        &format!(
                            "INSERT INTO layout (id, layout, by, at) VALUES (1, $1, $2, {NOW})"
                        ),
                        &[&layout, &me],
                    )
                    .map_err(err)?;
                }
            }
            tx.commit().map_err(err)
        })
    }
}
