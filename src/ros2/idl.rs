//! The ROS 2 interface definitions (`.msg` and `.srv` files) as type descriptions: the
//! subset of the ROS 2 interface language the station's interfaces use (basic types,
//! strings, arrays and sequences of them, nested messages), parsed into the
//! `type_description_interfaces/msg/TypeDescription` form of REP 2011 that the type hash is
//! computed over ([`super::type_hash`]).

use std::fmt;

/// What a field holds: `type_description_interfaces/msg/FieldType` (REP 2011).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldType {
    /// `FieldType.type_id`: the element's id (1 nested, 2..18 basic and strings) plus 48 for
    /// a fixed array, 96 for a bounded sequence, 144 for an unbounded sequence.
    pub type_id: u8,
    /// The array's size or the sequence's bound (0: none).
    pub capacity: u64,
    /// The bound of a bounded string (0: none).
    pub string_capacity: u64,
    /// The nested message's full name (`pkg/msg/Name`), empty for basic types.
    pub nested_type_name: String,
}

/// One field of a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// Field name.
    pub name: String,
    /// Its type.
    pub field_type: FieldType,
}

/// A message's description: `type_description_interfaces/msg/IndividualTypeDescription`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeDescription {
    /// Full name: `pkg/msg/Name` or `pkg/srv/Name_Request`.
    pub type_name: String,
    /// Fields in declaration order.
    pub fields: Vec<Field>,
}

/// Why an interface file cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file} line {line}: {message}")]
pub struct IdlError {
    /// The type being parsed.
    pub file: String,
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// Element type ids of `FieldType` (REP 2011, `type_description_interfaces/msg/FieldType`).
const BASIC: [(&str, u8); 15] = [
    ("int8", 2),
    ("uint8", 3),
    ("int16", 4),
    ("uint16", 5),
    ("int32", 6),
    ("uint32", 7),
    ("int64", 8),
    ("uint64", 9),
    ("float32", 10),
    ("float64", 11),
    // in the .msg language `char` is an alias of uint8 and `byte` of octet
    ("char", 3),
    ("bool", 15),
    ("byte", 16),
    ("string", 17),
    ("wstring", 18),
];

/// `FIELD_TYPE_NESTED_TYPE`.
pub const NESTED: u8 = 1;
/// Added to an element's id for a fixed array.
pub const ARRAY: u8 = 48;
/// Added to an element's id for a bounded sequence.
pub const BOUNDED_SEQUENCE: u8 = 96;
/// Added to an element's id for an unbounded sequence.
pub const UNBOUNDED_SEQUENCE: u8 = 144;

/// The one field rosidl gives a message without fields.
const EMPTY_MEMBER: &str = "structure_needs_at_least_one_member";

/// Parses the fields of one message (a `.msg` file, or one half of a `.srv` file) of package
/// `package`, named `type_name`. Comments and blank lines are skipped; constants and default
/// values are not supported (the station's interfaces have none) and are refused.
pub fn parse_message(
    package: &str,
    type_name: &str,
    text: &str,
) -> Result<TypeDescription, IdlError> {
    let mut fields = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or_default().trim();
        if line.is_empty() {
            continue;
        }
        let err = |message: String| IdlError {
            file: type_name.to_string(),
            line: i + 1,
            message,
        };
        let mut parts = line.split_whitespace();
        let (Some(ty), Some(name), None) = (parts.next(), parts.next(), parts.next()) else {
            return Err(err(format!(
                "expected `type name` (constants and default values are not supported): {line:?}"
            )));
        };
        if !is_field_name(name) {
            return Err(err(format!("{name:?} is not a field name")));
        }
        let field_type = parse_type(package, ty).map_err(err)?;
        fields.push(Field {
            name: name.to_string(),
            field_type,
        });
    }
    if fields.is_empty() {
        fields.push(Field {
            name: EMPTY_MEMBER.into(),
            field_type: basic(3),
        });
    }
    Ok(TypeDescription {
        type_name: type_name.to_string(),
        fields,
    })
}

/// A service's request and response (the two halves of a `.srv` file around `---`).
pub fn parse_service(
    package: &str,
    service: &str,
    text: &str,
) -> Result<(TypeDescription, TypeDescription), IdlError> {
    let lines: Vec<&str> = text.lines().collect();
    let Some(split) = lines.iter().position(|l| l.trim() == "---") else {
        return Err(IdlError {
            file: service.to_string(),
            line: lines.len(),
            message: "a service needs `---` between request and response".into(),
        });
    };
    let request = parse_message(
        package,
        &format!("{service}_Request"),
        &lines[..split].join("\n"),
    )?;
    let response = parse_message(
        package,
        &format!("{service}_Response"),
        &lines[split + 1..].join("\n"),
    )
    .map_err(|mut e| {
        e.line += split + 1;
        e
    })?;
    Ok((request, response))
}

fn is_field_name(name: &str) -> bool {
    let mut chars = name.chars();
    chars.next().is_some_and(|c| c.is_ascii_lowercase())
        && chars.all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        && !name.ends_with('_')
        && !name.contains("__")
}

fn basic(type_id: u8) -> FieldType {
    FieldType {
        type_id,
        capacity: 0,
        string_capacity: 0,
        nested_type_name: String::new(),
    }
}

/// `float64[]`, `uint8[16]`, `Trajectory[<=1]`, `pkg/Name` ... as a [`FieldType`].
fn parse_type(package: &str, ty: &str) -> Result<FieldType, String> {
    let (element, suffix) = match ty.find('[') {
        Some(i) => (&ty[..i], Some(&ty[i..])),
        None => (ty, None),
    };
    let mut field = if let Some((_, id)) = BASIC.iter().find(|(n, _)| *n == element) {
        basic(*id)
    } else if element.contains("<=") {
        return Err(format!("bounded strings are not supported: {ty:?}"));
    } else {
        let nested = match element.split_once('/') {
            None => format!("{package}/msg/{element}"),
            Some((pkg, name)) => format!("{pkg}/msg/{name}"),
        };
        let name = nested.rsplit('/').next().unwrap_or_default();
        if !name.starts_with(|c: char| c.is_ascii_uppercase())
            || !name.chars().all(|c| c.is_ascii_alphanumeric())
        {
            return Err(format!(
                "{element:?} is neither a basic type nor a message name"
            ));
        }
        FieldType {
            nested_type_name: nested,
            ..basic(NESTED)
        }
    };
    match suffix {
        None => {}
        Some("[]") => field.type_id += UNBOUNDED_SEQUENCE,
        Some(s) => {
            let inner = s
                .strip_prefix('[')
                .and_then(|s| s.strip_suffix(']'))
                .ok_or_else(|| format!("malformed array type {ty:?}"))?;
            let (bound, add) = match inner.strip_prefix("<=") {
                Some(b) => (b, BOUNDED_SEQUENCE),
                None => (inner, ARRAY),
            };
            field.capacity = bound
                .parse()
                .ok()
                .filter(|n| *n > 0)
                .ok_or_else(|| format!("malformed array size in {ty:?}"))?;
            field.type_id += add;
        }
    }
    Ok(field)
}

impl fmt::Display for TypeDescription {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} (", self.type_name)?;
        for (i, field) in self.fields.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(f, "{}: {}", field.name, field.field_type.type_id)?;
        }
        write!(f, ")")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn types_map_to_rep_2011_ids() {
        let d = parse_message(
            "p",
            "p/msg/T",
            "# c\nfloat64[] a  # x\nuint8[16] g\nTrajectory[<=1] t\nstd_msgs/String s\nbool b\n",
        )
        .unwrap();
        let ids: Vec<_> = d
            .fields
            .iter()
            .map(|f| (f.field_type.type_id, f.field_type.capacity))
            .collect();
        assert_eq!(ids, [(155, 0), (51, 16), (97, 1), (1, 0), (15, 0)]);
        assert_eq!(d.fields[2].field_type.nested_type_name, "p/msg/Trajectory");
        assert_eq!(
            d.fields[3].field_type.nested_type_name,
            "std_msgs/msg/String"
        );
    }

    #[test]
    fn constants_defaults_and_bad_names_are_refused() {
        for bad in [
            "int32 X=1",
            "int32 x 5",
            "float64 Bad",
            "strin x",
            "float64[0] x",
            "string<=5 x",
        ] {
            assert!(parse_message("p", "p/msg/T", bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn an_empty_request_gets_roslidls_placeholder() {
        let (req, res) = parse_service("p", "p/srv/S", "---\nbool ok\n").unwrap();
        assert_eq!(req.fields[0].name, EMPTY_MEMBER);
        assert_eq!(res.fields[0].name, "ok");
        assert!(parse_service("p", "p/srv/S", "bool ok\n").is_err());
    }
}
