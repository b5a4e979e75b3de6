//! The hash chains ([`crate::storage::chain`]) on PostgreSQL. A link is appended in the
//! transaction that writes its row: the head's row is locked by an upsert (instances writing
//! the accounts-and-patients chain at once take turns), the head and the row are written by
//! one statement. Schema version 4 added the columns and chained the rows written before it.

use postgres::GenericClient;

use super::{col, err};
use crate::storage::chain::{audit_content, cycle_content, ChainHead, ChainRow, Link};
use crate::storage::StoreError;

/// The head of `chain`, its row locked until the transaction ends.
pub(super) fn lock_head(tx: &mut impl GenericClient, chain: &str) -> Result<ChainHead, StoreError> {
    let row = tx
        .query_one(
            "INSERT INTO chain_heads (chain, seq, hash) VALUES ($1, 0, '')
             ON CONFLICT (chain) DO UPDATE SET seq = chain_heads.seq
             RETURNING seq, hash",
            &[&chain],
        )
        .map_err(err)?;
    Ok(ChainHead {
        chain: chain.to_string(),
        seq: col(&row, 0)?,
        hash: col(&row, 1)?,
    })
}

/// `WITH head AS (...)`: the statement prefix that moves a chain's head to `$1` (chain),
/// `$2` (seq), `$3` (hash) in the statement that writes the row.
pub(super) const MOVE_HEAD: &str =
    "WITH head AS (UPDATE chain_heads SET seq = $2, hash = $3 WHERE chain = $1) ";

/// Chains the rows written before the chain existed, in the order of their time stamps
/// (audit entries before cycles at the same time), inside the migration's transaction.
pub(super) fn backfill(tx: &mut impl GenericClient) -> Result<(), StoreError> {
    enum Row {
        Audit(i64),
        Cycle(i64, i64),
    }
    let mut rows: Vec<(f64, u8, String, String, Row)> = Vec::new();
    for r in tx
        .query(
            "SELECT id, at, actor, station, action, old, new FROM audit ORDER BY id",
            &[],
        )
        .map_err(err)?
    {
        let station: String = col(&r, 3)?;
        let at: f64 = col(&r, 1)?;
        let content = audit_content(
            at,
            &col::<String>(&r, 2)?,
            &station,
            &col::<String>(&r, 4)?,
            &col::<String>(&r, 5)?,
            &col::<String>(&r, 6)?,
        );
        rows.push((at, 0, station, content, Row::Audit(col(&r, 0)?)));
    }
    for r in tx
        .query(
            "SELECT c.session, c.cycle, c.at, c.payload, c.learned, c.flag, c.metrics, s.station
             FROM cycles c JOIN sessions s ON s.id = c.session ORDER BY c.session, c.cycle",
            &[],
        )
        .map_err(err)?
    {
        let (session, cycle, at): (i64, i64, f64) = (col(&r, 0)?, col(&r, 1)?, col(&r, 2)?);
        let content = cycle_content(
            session,
            cycle,
            at,
            &col::<String>(&r, 3)?,
            col(&r, 4)?,
            col::<Option<String>>(&r, 5)?.as_deref(),
            &col::<String>(&r, 6)?,
        );
        rows.push((at, 1, col(&r, 7)?, content, Row::Cycle(session, cycle)));
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut heads: std::collections::HashMap<String, ChainHead> = Default::default();
    for (_, _, chain, content, row) in rows {
        let head = heads
            .remove(&chain)
            .unwrap_or_else(|| ChainHead::empty(&chain));
        let (l, next) = head.append(&content);
        heads.insert(chain, next);
        match row {
            Row::Audit(id) => tx.execute(
                "UPDATE audit SET chain_seq = $1, chain_prev = $2, hash = $3 WHERE id = $4",
                &[&l.seq, &l.prev, &l.hash, &id],
            ),
            Row::Cycle(s, c) => tx.execute(
                "UPDATE cycles SET chain_seq = $1, chain_prev = $2, hash = $3
                 WHERE session = $4 AND cycle = $5",
                &[&l.seq, &l.prev, &l.hash, &s, &c],
            ),
        }
        .map_err(err)?;
    }
    for h in heads.values() {
        tx.execute(
            "INSERT INTO chain_heads (chain, seq, hash) VALUES ($1, $2, $3)",
            &[&h.chain, &h.seq, &h.hash],
        )
        .map_err(err)?;
    }
    Ok(())
}

fn link_of(r: &postgres::Row, first: usize) -> Result<Option<Link>, StoreError> {
    let seq: Option<i64> = col(r, first)?;
    let prev: Option<String> = col(r, first + 1)?;
    let hash: Option<String> = col(r, first + 2)?;
    Ok(match (seq, prev, hash) {
        (Some(seq), Some(prev), Some(hash)) => Some(Link { seq, prev, hash }),
        _ => None,
    })
}

/// Every chained row of `chain` (all chains: `None`) and the heads, for `verify`, in one
/// snapshot.
pub(super) fn rows(
    tx: &mut impl GenericClient,
    chain: Option<&str>,
) -> Result<(Vec<ChainRow>, Vec<ChainHead>), StoreError> {
    let mut out = Vec::new();
    for r in tx
        .query(
            "SELECT id, at, actor, station, action, old, new, chain_seq, chain_prev, hash
             FROM audit WHERE $1::TEXT IS NULL OR station = $1",
            &[&chain],
        )
        .map_err(err)?
    {
        let station: String = col(&r, 3)?;
        out.push(ChainRow {
            what: format!("audit entry {}", col::<i64>(&r, 0)?),
            content: audit_content(
                col(&r, 1)?,
                &col::<String>(&r, 2)?,
                &station,
                &col::<String>(&r, 4)?,
                &col::<String>(&r, 5)?,
                &col::<String>(&r, 6)?,
            ),
            link: link_of(&r, 7)?,
            chain: station,
        });
    }
    for r in tx
        .query(
            "SELECT c.session, c.cycle, c.at, c.payload, c.learned, c.flag, c.metrics,
                    c.chain_seq, c.chain_prev, c.hash, s.station
             FROM cycles c JOIN sessions s ON s.id = c.session
             WHERE $1::TEXT IS NULL OR s.station = $1",
            &[&chain],
        )
        .map_err(err)?
    {
        let (session, cycle): (i64, i64) = (col(&r, 0)?, col(&r, 1)?);
        out.push(ChainRow {
            what: format!("cycle {cycle} of session {session}"),
            content: cycle_content(
                session,
                cycle,
                col(&r, 2)?,
                &col::<String>(&r, 3)?,
                col(&r, 4)?,
                col::<Option<String>>(&r, 5)?.as_deref(),
                &col::<String>(&r, 6)?,
            ),
            link: link_of(&r, 7)?,
            chain: col(&r, 10)?,
        });
    }
    let heads = tx
        .query(
            "SELECT chain, seq, hash FROM chain_heads WHERE $1::TEXT IS NULL OR chain = $1",
            &[&chain],
        )
        .map_err(err)?
        .iter()
        .map(|r| {
            Ok(ChainHead {
                chain: col(r, 0)?,
                seq: col(r, 1)?,
                hash: col(r, 2)?,
            })
        })
        .collect::<Result<Vec<_>, StoreError>>()?;
    Ok((out, heads))
}
