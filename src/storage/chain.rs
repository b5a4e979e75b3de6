//! The tamper-evident record: every audit entry and every stored cycle is a link of a hash
//! chain, `hash_k = SHA-256(hash_(k-1) || "\n" || content_k)` (hex), with `hash_0 = ""`.
//! There is one chain per station (its audit entries and its sessions' cycles, in the order
//! they were written) and one, named `""`, for accounts and patients (the audit entries of
//! no station). Each row keeps its sequence number, the previous link's hash and its own;
//! each chain's head (last sequence number and hash) is kept apart, so a deleted last entry
//! shows too.
//!
//! What the chain shows: a value changed, a row deleted, two rows reordered, a row inserted
//! with SQL behind the service's back: [`verify`] names the first such entry of each chain.
//! What it cannot show: somebody with write access who recomputes every hash from the
//! altered entry on, and the head, or who cuts the tail off and sets the head back to the
//! last kept entry (the hash is keyed by nothing outside the database). The head's hash is
//! shown on the dashboard and printed by `rehab-ilc verify`; a copy kept elsewhere (a
//! printout, another system) tells such a rewrite too. What is chained: audit entries and
//! cycles; not the sessions table (which patient a session was for), the issued
//! trajectories, the alarm log or the overrides. Rows written before the chain existed (schema version 3 brought it) were
//! chained by the migration, in the order of their time stamps: the record is evidence from
//! the migration on.

use sha2::{Digest, Sha256};

/// The name of the accounts-and-patients chain.
pub const CLINIC_CHAIN: &str = "";

/// `SHA-256(prev || "\n" || content)`, in hex.
pub fn link(prev: &str, content: &str) -> String {
    let mut h = Sha256::new();
    h.update(prev.as_bytes());
    h.update(b"\n");
    h.update(content.as_bytes());
    let digest = h.finalize();
    let mut out = String::with_capacity(64);
    for b in digest {
        out.push_str(&format!("{b:02x}"));
    }
    out
}

/// The hashed content of an audit entry: its stored columns as a JSON array.
pub fn audit_content(
    at: f64,
    user: &str,
    station: &str,
    action: &str,
    old: &str,
    new: &str,
) -> String {
    serde_json::json!(["audit", at, user, station, action, old, new]).to_string()
}

/// The hashed content of a stored cycle: its stored columns as a JSON array.
#[allow(clippy::too_many_arguments)]
pub fn cycle_content(
    session: i64,
    cycle: i64,
    at: f64,
    payload: &str,
    learned: bool,
    flag: Option<&str>,
    metrics: &str,
) -> String {
    serde_json::json!(["cycle", session, cycle, at, payload, learned, flag, metrics]).to_string()
}

/// Where a new link goes: its sequence number and the hash it follows.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainHead {
    /// The chain (station id, or [`CLINIC_CHAIN`]).
    pub chain: String,
    /// The last link's sequence number (0: none yet).
    pub seq: i64,
    /// The last link's hash (`""`: none yet).
    pub hash: String,
}

impl ChainHead {
    /// The head of an empty chain.
    pub fn empty(chain: &str) -> Self {
        Self {
            chain: chain.to_string(),
            seq: 0,
            hash: String::new(),
        }
    }

    /// The link of `content` after this head, and the head after it.
    pub fn append(&self, content: &str) -> (Link, ChainHead) {
        let link = Link {
            seq: self.seq + 1,
            prev: self.hash.clone(),
            hash: self::link(&self.hash, content),
        };
        let head = ChainHead {
            chain: self.chain.clone(),
            seq: link.seq,
            hash: link.hash.clone(),
        };
        (link, head)
    }
}

/// The chain columns of one row.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    /// Sequence number within the chain (1, 2, ...).
    pub seq: i64,
    /// The previous link's hash.
    pub prev: String,
    /// This link's hash.
    pub hash: String,
}

/// A stored row as [`verify`] reads it: what it is, its content and its chain columns
/// (`None` where the columns are empty: a row nobody chained).
#[derive(Debug, Clone)]
pub struct ChainRow {
    /// The chain it belongs to by its content (its station).
    pub chain: String,
    /// What the row is, for the report: `audit entry 17`, `cycle 4 of session 2`.
    pub what: String,
    /// Its content ([`audit_content`], [`cycle_content`]).
    pub content: String,
    /// Its chain columns.
    pub link: Option<Link>,
}

/// What is wrong with one chain: the first entry found altered, deleted or inserted.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ChainBreak {
    /// The entry's content does not hash to its stored hash.
    Altered {
        /// The entry.
        entry: String,
        /// Its sequence number.
        seq: i64,
    },
    /// One or more entries are missing before this one (or at the end: `entry` is the head).
    Deleted {
        /// The entry after the gap (or `the head`).
        entry: String,
        /// The sequence number expected there.
        seq: i64,
    },
    /// The entry does not follow the one before it: inserted, or moved from elsewhere.
    Inserted {
        /// The entry.
        entry: String,
        /// Its sequence number, if it has one.
        seq: Option<i64>,
    },
}

impl std::fmt::Display for ChainBreak {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Altered { entry, seq } => write!(f, "{entry} (link {seq}) was altered"),
            Self::Deleted { entry, seq } => {
                write!(f, "link {seq} was deleted (found {entry} in its place)")
            }
            Self::Inserted {
                entry,
                seq: Some(seq),
            } => write!(
                f,
                "{entry} (link {seq}) does not follow the link before it: inserted or moved"
            ),
            Self::Inserted { entry, seq: None } => {
                write!(f, "{entry} was inserted outside the chain")
            }
        }
    }
}

/// One chain's state.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChainReport {
    /// The chain (station id, or `""` for accounts and patients).
    pub chain: String,
    /// Entries found in it.
    pub entries: usize,
    /// The head's sequence number and hash as stored.
    pub head_seq: i64,
    /// The head's hash as stored.
    pub head: String,
    /// The first problem found, if any.
    pub broken: Option<ChainBreak>,
}

/// Walks every chain of `rows` (any order) against the stored `heads`: each row's content
/// must hash to its hash from its previous hash, each link follow the one before it, the
/// sequence numbers run 1, 2, ... to the head. One report per chain, sorted by name.
pub fn verify(rows: Vec<ChainRow>, heads: &[ChainHead]) -> Vec<ChainReport> {
    let mut chains: std::collections::BTreeMap<String, Vec<ChainRow>> = Default::default();
    for h in heads {
        chains.entry(h.chain.clone()).or_default();
    }
    for r in rows {
        chains.entry(r.chain.clone()).or_default().push(r);
    }
    chains
        .into_iter()
        .map(|(chain, rows)| {
            let head = heads
                .iter()
                .find(|h| h.chain == chain)
                .cloned()
                .unwrap_or_else(|| ChainHead::empty(&chain));
            walk(chain, rows, head)
        })
        .collect()
}

fn walk(chain: String, mut rows: Vec<ChainRow>, head: ChainHead) -> ChainReport {
    let entries = rows.len();
    let report = |broken| ChainReport {
        chain: chain.clone(),
        entries,
        head_seq: head.seq,
        head: head.hash.clone(),
        broken,
    };
    if let Some(r) = rows.iter().find(|r| r.link.is_none()) {
        return report(Some(ChainBreak::Inserted {
            entry: r.what.clone(),
            seq: None,
        }));
    }
    rows.sort_by_key(|r| r.link.as_ref().map_or(0, |l| l.seq));
    let mut prev = String::new();
    let mut expected = 1;
    for r in &rows {
        let Some(l) = &r.link else { continue };
        if l.seq > expected {
            return report(Some(ChainBreak::Deleted {
                entry: r.what.clone(),
                seq: expected,
            }));
        }
        if link(&l.prev, &r.content) != l.hash {
            return report(Some(ChainBreak::Altered {
                entry: r.what.clone(),
                seq: l.seq,
            }));
        }
        if l.seq < expected || l.prev != prev {
            return report(Some(ChainBreak::Inserted {
                entry: r.what.clone(),
                seq: Some(l.seq),
            }));
        }
        prev = l.hash.clone();
        expected += 1;
    }
    if head.seq >= expected || (head.seq == expected - 1 && head.hash != prev) {
        let broken = if head.seq >= expected {
            ChainBreak::Deleted {
                entry: "the head".into(),
                seq: expected,
            }
        } else {
            ChainBreak::Inserted {
                entry: "the head".into(),
                seq: Some(head.seq),
            }
        };
        return report(Some(broken));
    }
    if head.seq < expected - 1 {
        let last = rows.last().map(|r| r.what.clone()).unwrap_or_default();
        return report(Some(ChainBreak::Inserted {
            entry: last,
            seq: Some(expected - 1),
        }));
    }
    report(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(n: usize) -> (Vec<ChainRow>, ChainHead) {
        let mut head = ChainHead::empty("s1");
        let mut rows = Vec::new();
        for i in 0..n {
            let content = audit_content(i as f64, "anna", "s1", "pause", "", "");
            let (link, next) = head.append(&content);
            rows.push(ChainRow {
                chain: "s1".into(),
                what: format!("audit entry {}", i + 1),
                content,
                link: Some(link),
            });
            head = next;
        }
        (rows, head)
    }

    fn first(rows: Vec<ChainRow>, head: &ChainHead) -> Option<ChainBreak> {
        verify(rows, std::slice::from_ref(head))
            .pop()
            .and_then(|r| r.broken)
    }

    /// An untouched chain verifies; each kind of tampering is named at its first entry.
    #[test]
    fn each_kind_of_tampering_is_named() {
        let (rows, head) = chain(5);
        assert_eq!(first(rows.clone(), &head), None);

        let mut altered = rows.clone();
        altered[2].content = audit_content(2.0, "mallory", "s1", "pause", "", "");
        assert!(matches!(
            first(altered, &head),
            Some(ChainBreak::Altered { seq: 3, .. })
        ));

        let mut deleted = rows.clone();
        deleted.remove(1);
        assert!(matches!(
            first(deleted, &head),
            Some(ChainBreak::Deleted { seq: 2, .. })
        ));
        let mut truncated = rows.clone();
        truncated.pop();
        assert!(matches!(
            first(truncated, &head),
            Some(ChainBreak::Deleted { seq: 5, .. })
        ));

        let mut reordered = rows.clone();
        let (a, b) = (reordered[1].link.clone(), reordered[2].link.clone());
        reordered[1].link = b;
        reordered[2].link = a;
        assert!(first(reordered, &head).is_some());

        let mut forged = rows.clone();
        forged.push(ChainRow {
            chain: "s1".into(),
            what: "audit entry 99".into(),
            content: audit_content(9.0, "mallory", "s1", "limits", "", ""),
            link: None,
        });
        assert!(matches!(
            first(forged, &head),
            Some(ChainBreak::Inserted { seq: None, .. })
        ));
        let mut appended = rows.clone();
        let content = audit_content(9.0, "mallory", "s1", "limits", "", "");
        let (link, _) = head.append(&content);
        appended.push(ChainRow {
            chain: "s1".into(),
            what: "audit entry 6".into(),
            content,
            link: Some(link),
        });
        assert!(first(appended, &head).is_some(), "beyond the head");
    }
}
