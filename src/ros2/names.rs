//! Names and key expressions of ROS 2 over Zenoh (rmw_zenoh's conventions, `docs/ros2.md`):
//! ROS names of the stations, the data keys of services and topics, and the liveliness
//! tokens by which ROS 2 nodes discover each other.

/// The ROS name of a station: its id with `-` written `_` (`station-1` -> `station_1`).
/// Station ids are `[a-z0-9-]`, so no two stations share a ROS name; an id starting with a
/// digit is no ROS name (ROS names start with a letter) and is refused.
pub fn station_ros_name(station: &str) -> Result<String, String> {
    if !station.starts_with(|c: char| c.is_ascii_lowercase()) {
        return Err(format!(
            "station {station:?}: over ROS 2 a station id must start with a letter \
             (its ROS name would not be valid)"
        ));
    }
    Ok(station.replace('-', "_"))
}

/// Checks a ROS namespace (`/` or `/a/b`, tokens of `[A-Za-z0-9_]` not starting with a
/// digit) and writes it without a trailing `/` (`/` stays `/`).
pub fn check_namespace(ns: &str) -> Result<String, String> {
    if ns == "/" {
        return Ok("/".into());
    }
    let trimmed = ns.strip_suffix('/').unwrap_or(ns);
    let ok = trimmed.starts_with('/') && trimmed[1..].split('/').all(is_token);
    if ok {
        Ok(trimmed.to_string())
    } else {
        Err(format!(
            "ros2.namespace {ns:?} must be `/` or `/a/b` with tokens of [A-Za-z0-9_] \
             starting with a letter or `_`"
        ))
    }
}

/// Checks a ROS node name (a token of `[A-Za-z0-9_]`, not starting with a digit).
pub fn check_node_name(name: &str) -> Result<(), String> {
    if is_token(name) {
        Ok(())
    } else {
        Err(format!(
            "ros2.node {name:?} must be a token of [A-Za-z0-9_] starting with a letter or `_`"
        ))
    }
}

fn is_token(t: &str) -> bool {
    !t.is_empty()
        && !t.starts_with(|c: char| c.is_ascii_digit())
        && t.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
}

/// `ns` + `/` + `name`, for a namespace as [`check_namespace`] writes it.
pub fn qualified(ns: &str, name: &str) -> String {
    if ns == "/" {
        format!("/{name}")
    } else {
        format!("{ns}/{name}")
    }
}

/// The DDS type name of a ROS type: `pkg/srv/Name` -> `pkg::srv::dds_::Name_`.
pub fn dds_type_name(ros_type: &str) -> String {
    let mut parts: Vec<&str> = ros_type.split('/').collect();
    let name = parts.pop().unwrap_or_default();
    format!("{}::dds_::{name}_", parts.join("::"))
}

/// The data key of a service or topic: `<domain>/<name without its leading and trailing
/// '/'>/<DDS type>/<type hash>`.
pub fn data_key(domain: u32, qualified_name: &str, ros_type: &str, hash: &str) -> String {
    format!(
        "{domain}/{}/{}/{hash}",
        qualified_name.trim_matches('/'),
        dds_type_name(ros_type)
    )
}

/// A name inside one chunk of a liveliness token: `/` written `%`, an empty name `%`.
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".into()
    } else {
        name.replace('/', "%")
    }
}

/// The inverse of [`mangle`].
pub fn demangle(chunk: &str) -> String {
    if chunk == "%" {
        String::new()
    } else {
        chunk.replace('%', "/")
    }
}

/// What a liveliness token stands for (rmw_zenoh's entity kinds).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    /// `NN`: a node.
    Node,
    /// `MP`: a publisher.
    Publisher,
    /// `MS`: a subscription.
    Subscription,
    /// `SS`: a service server.
    Service,
    /// `SC`: a service client.
    Client,
}

impl EntityKind {
    /// The token's code.
    pub fn code(self) -> &'static str {
        match self {
            Self::Node => "NN",
            Self::Publisher => "MP",
            Self::Subscription => "MS",
            Self::Service => "SS",
            Self::Client => "SC",
        }
    }

    fn parse(code: &str) -> Option<Self> {
        [
            Self::Node,
            Self::Publisher,
            Self::Subscription,
            Self::Service,
            Self::Client,
        ]
        .into_iter()
        .find(|k| k.code() == code)
    }
}

/// The node a token belongs to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeToken {
    /// ROS domain id.
    pub domain: u32,
    /// The Zenoh session id of the node's process.
    pub zid: String,
    /// The node's number within its session.
    pub node_id: u64,
    /// Namespace (`/` or `/a/b`).
    pub namespace: String,
    /// Node name.
    pub name: String,
}

/// A service, client, publisher or subscription of a node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EntityToken {
    /// Its node.
    pub node: NodeToken,
    /// The entity's number within its session.
    pub entity_id: u64,
    /// What it is.
    pub kind: EntityKind,
    /// The fully qualified service or topic name.
    pub name: String,
    /// Its ROS type (`pkg/srv/Name`).
    pub ros_type: String,
    /// Its type hash.
    pub hash: String,
    /// Its QoS, as rmw_zenoh writes it ([`SERVICE_QOS`], [`LATCHED_QOS`]).
    pub qos: String,
}

/// The liveliness key space of ROS 2.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// The QoS of services in tokens (reliable, volatile, keep last 10; rmw's defaults).
pub const SERVICE_QOS: &str = "::,10:,:,:,,";

/// The QoS of the status topic in tokens: transient local, keep last 1.
pub const LATCHED_QOS: &str = ":1:,1:,:,:,,";

impl NodeToken {
    /// `@ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/%/<namespace>/<name>`.
    pub fn key(&self) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{}/NN/%/{}/{}",
            self.domain,
            self.zid,
            self.node_id,
            self.node_id,
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }
}

impl EntityToken {
    /// `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/%/<namespace>/<node>/<name>/
    /// <DDS type>/<hash>/<qos>`.
    pub fn key(&self) -> String {
        let n = &self.node;
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{}/{}/%/{}/{}/{}/{}/{}/{}",
            n.domain,
            n.zid,
            n.node_id,
            self.entity_id,
            self.kind.code(),
            mangle(&n.namespace),
            mangle(&n.name),
            mangle(&self.name),
            dds_type_name(&self.ros_type),
            self.hash,
            self.qos
        )
    }

    /// Reads an entity's token (`None` for a node's token or anything else).
    pub fn parse(key: &str) -> Option<Self> {
        let parts: Vec<&str> = key.split('/').collect();
        let [ADMIN_SPACE, domain, zid, node_id, entity_id, kind, _enclave, ns, node, name, ty, hash, qos] =
            parts[..]
        else {
            return None;
        };
        let kind = EntityKind::parse(kind).filter(|k| *k != EntityKind::Node)?;
        let ros_type = ros_type_name(ty)?;
        Some(Self {
            node: NodeToken {
                domain: domain.parse().ok()?,
                zid: zid.to_string(),
                node_id: node_id.parse().ok()?,
                namespace: match demangle(ns) {
                    n if n.is_empty() => "/".into(),
                    n => n,
                },
                name: demangle(node),
            },
            entity_id: entity_id.parse().ok()?,
            kind,
            name: demangle(name),
            ros_type,
            hash: hash.to_string(),
            qos: qos.to_string(),
        })
    }
}

/// The inverse of [`dds_type_name`].
fn ros_type_name(dds: &str) -> Option<String> {
    let (path, name) = dds.rsplit_once("::dds_::")?;
    let name = name.strip_suffix('_')?;
    Some(format!("{}/{name}", path.replace("::", "/")))
}

/// A key expression matching every client token of the service `qualified_name`, on any
/// node of `domain`.
pub fn clients_of(domain: u32, qualified_name: &str) -> String {
    format!(
        "{ADMIN_SPACE}/{domain}/*/*/*/SC/*/*/*/{}/**",
        mangle(qualified_name)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn station_ids_become_ros_names() {
        assert_eq!(station_ros_name("station-1").unwrap(), "station_1");
        assert!(station_ros_name("1st").is_err());
        assert_eq!(check_namespace("/rehab/").unwrap(), "/rehab");
        assert_eq!(check_namespace("/").unwrap(), "/");
        for bad in ["rehab", "/re-hab", "/1a", "//"] {
            assert!(check_namespace(bad).is_err(), "{bad}");
        }
        assert!(check_node_name("rehab_ilc").is_ok());
        assert!(check_node_name("rehab-ilc").is_err());
    }

    /// The data key and tokens of a service `/add_two_ints` of
    /// `example_interfaces/srv/AddTwoInts` on domain 0, in the form rmw_zenoh's design
    /// document gives (`docs/design.md` of ros2/rmw_zenoh).
    #[test]
    fn keys_and_tokens_follow_rmw_zenoh() {
        let hash = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a";
        assert_eq!(
            data_key(
                0,
                "/add_two_ints",
                "example_interfaces/srv/AddTwoInts",
                hash
            ),
            format!("0/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{hash}")
        );
        let node = NodeToken {
            domain: 0,
            zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            node_id: 0,
            namespace: "/".into(),
            name: "add_two_ints_server".into(),
        };
        assert_eq!(
            node.key(),
            "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/add_two_ints_server"
        );
        let server = EntityToken {
            node,
            entity_id: 10,
            kind: EntityKind::Service,
            name: "/add_two_ints".into(),
            ros_type: "example_interfaces/srv/AddTwoInts".into(),
            hash: hash.into(),
            qos: SERVICE_QOS.into(),
        };
        let key = server.key();
        assert_eq!(
            key,
            format!(
                "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/10/SS/%/%/add_two_ints_server/\
                 %add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{hash}/::,10:,:,:,,"
            )
        );
        assert_eq!(EntityToken::parse(&key), Some(server));
        assert_eq!(EntityToken::parse("@ros2_lv/0/z/0/0/NN/%/%/n"), None);
    }
}
