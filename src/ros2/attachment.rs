//! The attachment of every ROS 2 sample, query and reply over Zenoh (rmw_zenoh from 0.2.4,
//! Kilted, Rolling): the sequence number (i64), the source timestamp [ns since the Unix
//! epoch] (i64), then the 16-byte GID of the sending entity with its length, as zenoh-ext's
//! serialiser writes them: 33 bytes, little endian, the length a LEB128 byte (16).
//! A service's reply echoes the request's sequence number and GID, with its own timestamp;
//! that is how the client pairs them.

/// Size of a GID [bytes].
pub const GID_LEN: usize = 16;

/// Size of the attachment [bytes].
pub const ATTACHMENT_LEN: usize = 8 + 8 + 1 + GID_LEN;

/// A sample's or request's attachment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Per-entity sequence number.
    pub sequence: i64,
    /// Source timestamp [ns since the Unix epoch].
    pub timestamp_ns: i64,
    /// The sending entity's GID.
    pub gid: [u8; GID_LEN],
}

/// Why an attachment cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "not an rmw_zenoh attachment ({0} bytes; expected {ATTACHMENT_LEN}: sequence number, \
     timestamp, 16-byte GID)"
)]
pub struct AttachmentError(pub usize);

impl Attachment {
    /// The 33 bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(ATTACHMENT_LEN);
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.timestamp_ns.to_le_bytes());
        out.push(GID_LEN as u8);
        out.extend_from_slice(&self.gid);
        out
    }

    /// Reads the 33 bytes (anything else is refused).
    pub fn parse(bytes: &[u8]) -> Result<Self, AttachmentError> {
        let err = AttachmentError(bytes.len());
        if bytes.len() != ATTACHMENT_LEN || bytes[16] as usize != GID_LEN {
            return Err(err);
        }
        let word = |i: usize| i64::from_le_bytes(bytes[i..i + 8].try_into().unwrap_or_default());
        let mut gid = [0; GID_LEN];
        gid.copy_from_slice(&bytes[17..]);
        Ok(Self {
            sequence: word(0),
            timestamp_ns: word(8),
            gid,
        })
    }

    /// The reply to a request with this attachment: the same sequence number and GID,
    /// stamped `timestamp_ns`.
    pub fn reply(&self, timestamp_ns: i64) -> Self {
        Self {
            timestamp_ns,
            ..*self
        }
    }
}

/// A GID for an entity of this service: the first 16 bytes of the SHA-256 of its liveliness
/// token (rmw_zenoh takes an XXH3 hash of the token; any stable, distinct 16 bytes serve).
pub fn gid_of(token: &str) -> [u8; GID_LEN] {
    use sha2::{Digest, Sha256};
    let digest = Sha256::digest(token.as_bytes());
    let mut gid = [0; GID_LEN];
    gid.copy_from_slice(&digest[..GID_LEN]);
    gid
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_attachment_is_33_bytes_and_reads_back() {
        let a = Attachment {
            sequence: 7,
            timestamp_ns: 1_700_000_000_000_000_000,
            gid: [0xab; GID_LEN],
        };
        let bytes = a.to_bytes();
        assert_eq!(bytes.len(), 33);
        assert_eq!(&bytes[..8], &[7, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(bytes[16], 16);
        assert_eq!(Attachment::parse(&bytes), Ok(a));
        assert!(Attachment::parse(&bytes[..32]).is_err());
        let mut wrong_len = bytes.clone();
        wrong_len[16] = 15;
        assert!(Attachment::parse(&wrong_len).is_err());
        assert_eq!(a.reply(5).sequence, 7);
    }
}
