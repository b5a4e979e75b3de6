//! ROS 2 type hashes (RIHS01, REP 2011): `RIHS01_` + the SHA-256 (hex) of a canonical JSON of
//! the type's description and of every type it refers to, directly or not, sorted by name.
//! The JSON is rosidl's (`rosidl_generator_type_description.calculate_type_hash`): keys in a
//! fixed order, default values left out, `", "` and `": "` as separators, ASCII only.
//! `tests/ros2.rs` checks the hashes of the station's interfaces against rosidl's own
//! generator and those of standard types against their published values.

use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;
use sha2::{Digest, Sha256};

use super::idl::{parse_message, parse_service, Field, FieldType, IdlError, TypeDescription};

/// The types a hash may refer to, by full name.
#[derive(Debug, Clone)]
pub struct TypeSet {
    types: BTreeMap<String, TypeDescription>,
}

/// A type name the set does not hold.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("type {0} is not known (add its package's description first)")]
pub struct UnknownType(pub String);

fn field(name: &str, type_id: u8, capacity: u64, nested: &str) -> Field {
    Field {
        name: name.into(),
        field_type: FieldType {
            type_id,
            capacity,
            string_capacity: 0,
            nested_type_name: nested.into(),
        },
    }
}

const TIME: &str = "builtin_interfaces/msg/Time";
const EVENT_INFO: &str = "service_msgs/msg/ServiceEventInfo";

impl Default for TypeSet {
    /// The two types every service's event message refers to:
    /// `builtin_interfaces/msg/Time` and `service_msgs/msg/ServiceEventInfo`.
    fn default() -> Self {
        let mut set = Self {
            types: BTreeMap::new(),
        };
        set.insert(TypeDescription {
            type_name: TIME.into(),
            fields: vec![field("sec", 6, 0, ""), field("nanosec", 7, 0, "")],
        });
        set.insert(TypeDescription {
            type_name: EVENT_INFO.into(),
            fields: vec![
                field("event_type", 3, 0, ""),
                field("stamp", 1, 0, TIME),
                field("client_gid", 51, 16, ""),
                field("sequence_number", 8, 0, ""),
            ],
        });
        set
    }
}

impl TypeSet {
    /// Adds a description (replacing one of the same name).
    pub fn insert(&mut self, description: TypeDescription) {
        self.types
            .insert(description.type_name.clone(), description);
    }

    /// Adds the message `package/msg/name` from its `.msg` text.
    pub fn add_message(
        &mut self,
        package: &str,
        name: &str,
        text: &str,
    ) -> Result<String, IdlError> {
        let type_name = format!("{package}/msg/{name}");
        self.insert(parse_message(package, &type_name, text)?);
        Ok(type_name)
    }

    /// Adds the service `package/srv/name` from its `.srv` text, as rosidl does: its request
    /// and response, its event message (`info`, then the request and the response each as a
    /// sequence of at most one) and the service type of the three.
    pub fn add_service(
        &mut self,
        package: &str,
        name: &str,
        text: &str,
    ) -> Result<String, IdlError> {
        let service = format!("{package}/srv/{name}");
        let (request, response) = parse_service(package, &service, text)?;
        let event = format!("{service}_Event");
        self.insert(TypeDescription {
            type_name: event.clone(),
            fields: vec![
                field("info", 1, 0, EVENT_INFO),
                field("request", 97, 1, &request.type_name),
                field("response", 97, 1, &response.type_name),
            ],
        });
        self.insert(TypeDescription {
            type_name: service.clone(),
            fields: vec![
                field("request_message", 1, 0, &request.type_name),
                field("response_message", 1, 0, &response.type_name),
                field("event_message", 1, 0, &event),
            ],
        });
        self.insert(request);
        self.insert(response);
        Ok(service)
    }

    /// A description by full name.
    pub fn get(&self, type_name: &str) -> Option<&TypeDescription> {
        self.types.get(type_name)
    }

    /// The canonical JSON that the hash of `type_name` is taken over.
    pub fn hashed_json(&self, type_name: &str) -> Result<String, UnknownType> {
        let top = self.lookup(type_name)?;
        let mut referenced = BTreeSet::new();
        let mut queue: Vec<&str> = nested_names(top).collect();
        while let Some(name) = queue.pop() {
            if referenced.insert(name.to_string()) {
                queue.extend(nested_names(self.lookup(name)?));
            }
        }
        let referenced = referenced
            .iter()
            .map(|n| self.lookup(n).map(Json::from))
            .collect::<Result<Vec<_>, _>>()?;
        let full = FullJson {
            type_description: Json::from(top),
            referenced_type_descriptions: referenced,
        };
        let mut out = Vec::new();
        let mut ser = serde_json::Serializer::with_formatter(&mut out, PythonSeparators);
        full.serialize(&mut ser)
            .map_err(|e| UnknownType(e.to_string()))?;
        Ok(String::from_utf8(out).unwrap_or_default())
    }

    /// `RIHS01_<64 hex>` of `type_name`.
    pub fn hash(&self, type_name: &str) -> Result<String, UnknownType> {
        let json = self.hashed_json(type_name)?;
        let digest = Sha256::digest(json.as_bytes());
        let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
        Ok(format!("RIHS01_{hex}"))
    }

    fn lookup(&self, name: &str) -> Result<&TypeDescription, UnknownType> {
        self.types
            .get(name)
            .ok_or_else(|| UnknownType(name.to_string()))
    }
}

fn nested_names(d: &TypeDescription) -> impl Iterator<Item = &str> {
    d.fields
        .iter()
        .map(|f| f.field_type.nested_type_name.as_str())
        .filter(|n| !n.is_empty())
}

/// `TypeDescription` as REP 2011 hashes it (field order matters: it is the JSON's).
#[derive(Serialize)]
struct FullJson<'a> {
    type_description: Json<'a>,
    referenced_type_descriptions: Vec<Json<'a>>,
}

#[derive(Serialize)]
struct Json<'a> {
    type_name: &'a str,
    fields: Vec<FieldJson<'a>>,
}

#[derive(Serialize)]
struct FieldJson<'a> {
    name: &'a str,
    #[serde(rename = "type")]
    field_type: TypeJson<'a>,
}

#[derive(Serialize)]
struct TypeJson<'a> {
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: &'a str,
}

impl<'a> From<&'a TypeDescription> for Json<'a> {
    fn from(d: &'a TypeDescription) -> Self {
        Json {
            type_name: &d.type_name,
            fields: d
                .fields
                .iter()
                .map(|f| FieldJson {
                    name: &f.name,
                    field_type: TypeJson {
                        type_id: f.field_type.type_id,
                        capacity: f.field_type.capacity,
                        string_capacity: f.field_type.string_capacity,
                        nested_type_name: &f.field_type.nested_type_name,
                    },
                })
                .collect(),
        }
    }
}

/// Python's `json.dumps(..., separators=(", ", ": "))`.
struct PythonSeparators;

/// `", "` before every item of an array or object but the first.
fn item_separator<W: ?Sized + std::io::Write>(writer: &mut W, first: bool) -> std::io::Result<()> {
    if first {
        Ok(())
    } else {
        writer.write_all(b", ")
    }
}

impl serde_json::ser::Formatter for PythonSeparators {
    fn begin_array_value<W: ?Sized + std::io::Write>(
        &mut self,
        writer: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        item_separator(writer, first)
    }

    fn begin_object_key<W: ?Sized + std::io::Write>(
        &mut self,
        writer: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        item_separator(writer, first)
    }

    fn begin_object_value<W: ?Sized + std::io::Write>(
        &mut self,
        writer: &mut W,
    ) -> std::io::Result<()> {
        writer.write_all(b": ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Published values: the descriptions installed by the `ros-std-msgs`, `ros-std-srvs`,
    /// `ros-service-msgs` and `ros-builtin-interfaces` packages (ROS 2 Kilted).
    #[test]
    fn standard_types_hash_to_their_published_values() {
        let mut set = TypeSet::default();
        set.add_message("std_msgs", "String", "string data\n")
            .unwrap();
        set.add_service("std_srvs", "Trigger", "---\nbool success\nstring message\n")
            .unwrap();
        set.add_service(
            "std_srvs",
            "SetBool",
            "bool data\n---\nbool success\nstring message\n",
        )
        .unwrap();
        for (name, hash) in [
            (
                "std_msgs/msg/String",
                "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
            ),
            (
                "builtin_interfaces/msg/Time",
                "b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
            ),
            (
                "service_msgs/msg/ServiceEventInfo",
                "41bcbbe07a75c9b52bc96bfd5c24d7f0fc0a08c0cb7921b3373c5732345a6f45",
            ),
            (
                "std_srvs/srv/Trigger",
                "eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f",
            ),
            (
                "std_srvs/srv/Trigger_Request",
                "d010825374ce8918e72bfd826c82603e60f45419e932ea976f807b74a863a199",
            ),
            (
                "std_srvs/srv/Trigger_Event",
                "ec4a1d26b0575e61906890342aba9523a2360e9845857c5590fa6e23bc39e1c2",
            ),
            (
                "std_srvs/srv/SetBool",
                "abe9e4bb6b41b40e6789712c00ec8871923e089af3f667a79992a428cff2da0a",
            ),
            (
                "std_srvs/srv/SetBool_Response",
                "d0814e7f7b4880ab77e9c57426c7aa1562ab69f11eef8e2e968812f9cbd0b059",
            ),
        ] {
            assert_eq!(set.hash(name).unwrap(), format!("RIHS01_{hash}"), "{name}");
        }
    }

    #[test]
    fn the_hashed_json_is_rosidls() {
        let mut set = TypeSet::default();
        set.add_message("std_msgs", "String", "string data")
            .unwrap();
        assert_eq!(
            set.hashed_json("std_msgs/msg/String").unwrap(),
            r#"{"type_description": {"type_name": "std_msgs/msg/String", "fields": [{"name": "data", "type": {"type_id": 17, "capacity": 0, "string_capacity": 0, "nested_type_name": ""}}]}, "referenced_type_descriptions": []}"#
        );
        assert!(set.hash("std_msgs/msg/Header").is_err());
    }
}
