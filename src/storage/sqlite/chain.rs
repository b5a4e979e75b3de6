//! The hash chains ([`crate::storage::chain`]) on SQLite: each audit entry and cycle is
//! linked in the transaction that writes it; schema version 3 added the columns and chained
//! the rows written before it.

use rusqlite::{params, Connection, OptionalExtension};

use super::{err, execute_cached};
use crate::storage::chain::{audit_content, cycle_content, ChainHead, ChainRow, Link};
use crate::storage::StoreError;

/// The head of `chain` as stored (empty if it has none).
fn head(tx: &Connection, chain: &str) -> Result<ChainHead, StoreError> {
    let mut stmt = tx
        .prepare_cached("SELECT seq, hash FROM chain_heads WHERE chain = ?1")
        .map_err(err)?;
    let found = stmt
        .query_row(params![chain], |r| Ok((r.get(0)?, r.get(1)?)))
        .optional()
        .map_err(err)?;
    Ok(match found {
        Some((seq, hash)) => ChainHead {
            chain: chain.to_string(),
            seq,
            hash,
        },
        None => ChainHead::empty(chain),
    })
}

/// The link of `content` at the end of `chain`, its head moved on (inside `tx`).
pub(super) fn append(tx: &Connection, chain: &str, content: &str) -> Result<Link, StoreError> {
    let (link, next) = head(tx, chain)?.append(content);
    execute_cached(
        tx,
        "INSERT INTO chain_heads (chain, seq, hash) VALUES (?1, ?2, ?3)
         ON CONFLICT (chain) DO UPDATE SET seq = excluded.seq, hash = excluded.hash",
        params![next.chain, next.seq, next.hash],
    )
    .map_err(err)?;
    Ok(link)
}

/// Chains the rows written before the chain existed, in the order of their time stamps
/// (audit entries before cycles at the same time), inside the migration's transaction.
pub(super) fn backfill(tx: &Connection) -> Result<(), StoreError> {
    enum Row {
        Audit(i64),
        Cycle(i64, i64),
    }
    let mut rows: Vec<(f64, u8, String, String, Row)> = Vec::new();
    {
        let mut stmt = tx
            .prepare("SELECT id, at, user, station, action, old, new FROM audit ORDER BY id")
            .map_err(err)?;
        let mut q = stmt.query([]).map_err(err)?;
        while let Some(r) = q.next().map_err(err)? {
            let (id, at, station): (i64, f64, String) = (
                r.get(0).map_err(err)?,
                r.get(1).map_err(err)?,
                r.get(3).map_err(err)?,
            );
            let content = audit_content(
                at,
                &r.get::<_, String>(2).map_err(err)?,
                &station,
                &r.get::<_, String>(4).map_err(err)?,
                &r.get::<_, String>(5).map_err(err)?,
                &r.get::<_, String>(6).map_err(err)?,
            );
            rows.push((at, 0, station, content, Row::Audit(id)));
        }
        let mut stmt = tx
            .prepare(
                "SELECT c.session, c.cycle, c.at, c.payload, c.learned, c.flag, c.metrics, s.station
                 FROM cycles c JOIN sessions s ON s.id = c.session ORDER BY c.session, c.cycle",
            )
            .map_err(err)?;
        let mut q = stmt.query([]).map_err(err)?;
        while let Some(r) = q.next().map_err(err)? {
            let (session, cycle, at): (i64, i64, f64) = (
                r.get(0).map_err(err)?,
                r.get(1).map_err(err)?,
                r.get(2).map_err(err)?,
            );
            let content = cycle_content(
                session,
                cycle,
                at,
                &r.get::<_, String>(3).map_err(err)?,
                r.get(4).map_err(err)?,
                r.get::<_, Option<String>>(5).map_err(err)?.as_deref(),
                &r.get::<_, String>(6).map_err(err)?,
            );
            let station: String = r.get(7).map_err(err)?;
            rows.push((at, 1, station, content, Row::Cycle(session, cycle)));
        }
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for (_, _, chain, content, row) in rows {
        let l = append(tx, &chain, &content)?;
        match row {
            Row::Audit(id) => tx.execute(
                "UPDATE audit SET chain_seq = ?1, chain_prev = ?2, hash = ?3 WHERE id = ?4",
                params![l.seq, l.prev, l.hash, id],
            ),
            Row::Cycle(s, c) => tx.execute(
                "UPDATE cycles SET chain_seq = ?1, chain_prev = ?2, hash = ?3
                 WHERE session = ?4 AND cycle = ?5",
                params![l.seq, l.prev, l.hash, s, c],
            ),
        }
        .map_err(err)?;
    }
    Ok(())
}

fn link_of(r: &rusqlite::Row<'_>, first: usize) -> rusqlite::Result<Option<Link>> {
    let seq: Option<i64> = r.get(first)?;
    let prev: Option<String> = r.get(first + 1)?;
    let hash: Option<String> = r.get(first + 2)?;
    Ok(match (seq, prev, hash) {
        (Some(seq), Some(prev), Some(hash)) => Some(Link { seq, prev, hash }),
        _ => None,
    })
}

/// Every chained row of `chain` (all chains: `None`) and the heads, for `verify`.
pub(super) fn rows(
    conn: &Connection,
    chain: Option<&str>,
) -> Result<(Vec<ChainRow>, Vec<ChainHead>), StoreError> {
    // one snapshot (WAL): an entry committed meanwhile is in both the rows and the heads, or
    // in neither
    let snapshot = conn.unchecked_transaction().map_err(err)?;
    let conn: &Connection = &snapshot;
    let mut out = Vec::new();
    let mut stmt = conn
        .prepare(
            "SELECT id, at, user, station, action, old, new, chain_seq, chain_prev, hash
             FROM audit WHERE ?1 IS NULL OR station = ?1",
        )
        .map_err(err)?;
    let audit = stmt
        .query_map(params![chain], |r| {
            let station: String = r.get(3)?;
            Ok(ChainRow {
                what: format!("audit entry {}", r.get::<_, i64>(0)?),
                content: audit_content(
                    r.get(1)?,
                    &r.get::<_, String>(2)?,
                    &station,
                    &r.get::<_, String>(4)?,
                    &r.get::<_, String>(5)?,
                    &r.get::<_, String>(6)?,
                ),
                link: link_of(r, 7)?,
                chain: station,
            })
        })
        .map_err(err)?;
    for r in audit {
        out.push(r.map_err(err)?);
    }
    let mut stmt = conn
        .prepare(
            "SELECT c.session, c.cycle, c.at, c.payload, c.learned, c.flag, c.metrics,
                    c.chain_seq, c.chain_prev, c.hash, s.station
             FROM cycles c JOIN sessions s ON s.id = c.session
             WHERE ?1 IS NULL OR s.station = ?1",
        )
        .map_err(err)?;
    let cycles = stmt
        .query_map(params![chain], |r| {
            let (session, cycle): (i64, i64) = (r.get(0)?, r.get(1)?);
            Ok(ChainRow {
                what: format!("cycle {cycle} of session {session}"),
                content: cycle_content(
                    session,
                    cycle,
                    r.get(2)?,
                    &r.get::<_, String>(3)?,
                    r.get(4)?,
                    r.get::<_, Option<String>>(5)?.as_deref(),
                    &r.get::<_, String>(6)?,
                ),
                link: link_of(r, 7)?,
                chain: r.get(10)?,
            })
        })
        .map_err(err)?;
    for r in cycles {
        out.push(r.map_err(err)?);
    }
    let mut stmt = conn
        .prepare("SELECT chain, seq, hash FROM chain_heads WHERE ?1 IS NULL OR chain = ?1")
        .map_err(err)?;
    let heads = stmt
        .query_map(params![chain], |r| {
            Ok(ChainHead {
                chain: r.get(0)?,
                seq: r.get(1)?,
                hash: r.get(2)?,
            })
        })
        .map_err(err)?
        .collect::<Result<Vec<_>, _>>()
        .map_err(err)?;
    Ok((out, heads))
}
