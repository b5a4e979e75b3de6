//! ROS 2 over Zenoh, the encodings: what a ROS 2 node using rmw_zenoh sends and expects,
//! so that the station service answers ROS 2 service calls itself (`docs/ros2.md`). Pure:
//! no Zenoh session, no station; the adapter is [`crate::service::ros2`].
//!
//! - [`idl`]: the `.msg`/`.srv` files of `ros2/rehab_ilc_interfaces/` as type descriptions;
//! - [`type_hash`]: their RIHS01 type hashes (REP 2011);
//! - [`cdr`]: the CDR payload encoding (XCDR1, little endian);
//! - [`attachment`]: the 33-byte attachment (sequence number, timestamp, GID);
//! - [`names`]: ROS names of the stations, data keys and liveliness tokens;
//! - [`interfaces`]: the station's services and status topic as protocol messages.

pub mod attachment;
pub mod cdr;
pub mod idl;
pub mod interfaces;
pub mod names;
pub mod type_hash;
