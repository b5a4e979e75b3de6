//! The law registry: every law's identity in one list. The command line, the `step` format,
//! the station configuration, the dashboard's controls and selector, the study and the JSON
//! schemas all take the names, labels and descriptions from here (paper defaults:
//! [`super::LawConfig::paper`]).

use std::fmt;
use std::str::FromStr;

use schemars::gen::SchemaGenerator;
use schemars::schema::{InstanceType, Metadata, Schema, SchemaObject, SubschemaValidation};
use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use thiserror::Error;

/// A learning law, by name: the paper's five and the variant AOILC-N.
///
/// On the wire (JSON, TOML, the command line, the database) a law is its [`LawName::as_str`];
/// an unknown name is refused with the list of valid ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LawName {
    /// P-type, eq. (4).
    Ptype,
    /// Higher-order ILC, eq. (8).
    Hoilc,
    /// Norm-optimal ILC (Ketelhut et al. 2019).
    Noilc,
    /// Robust ILC, constant W (Son et al. 2013).
    Roilc,
    /// Adaptive robust ILC (W re-identified every cycle).
    Aoilc,
    /// AOILC-N, the variant beyond the paper: noise-aware W, one uncertainty block per
    /// channel, half steps once max |M| < 1 Nm (see `docs/reproduction.md`).
    AoilcN,
}

impl LawName {
    /// Every law, in the paper's order (the variant last).
    pub const ALL: [LawName; 6] = [
        Self::Ptype,
        Self::Hoilc,
        Self::Noilc,
        Self::Roilc,
        Self::Aoilc,
        Self::AoilcN,
    ];

    /// The names at the interfaces, in the order of [`LawName::ALL`].
    pub const NAMES: [&'static str; 6] = {
        let mut names = [""; 6];
        let mut i = 0;
        while i < names.len() {
            names[i] = Self::ALL[i].as_str();
            i += 1;
        }
        names
    };

    /// The stable name used at every interface (`ptype`, ..., `aoilc-n`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Ptype => "ptype",
            Self::Hoilc => "hoilc",
            Self::Noilc => "noilc",
            Self::Roilc => "roilc",
            Self::Aoilc => "aoilc",
            Self::AoilcN => "aoilc-n",
        }
    }

    /// The name for people (the dashboard's selector, help texts): `P-type`, ..., `AOILC-N`.
    pub const fn label(self) -> &'static str {
        match self {
            Self::Ptype => "P-type",
            Self::Hoilc => "HOILC",
            Self::Noilc => "NOILC",
            Self::Roilc => "ROILC",
            Self::Aoilc => "AOILC",
            Self::AoilcN => "AOILC-N",
        }
    }

    /// One sentence on what the law is (JSON schemas, help texts).
    pub const fn description(self) -> &'static str {
        match self {
            Self::Ptype => "P-type, eq. (4).",
            Self::Hoilc => "Higher-order ILC, eq. (8).",
            Self::Noilc => "Norm-optimal ILC (Ketelhut et al. 2019).",
            Self::Roilc => "Robust ILC, constant W (Son et al. 2013).",
            Self::Aoilc => "Adaptive robust ILC (W re-identified every cycle).",
            Self::AoilcN => {
                "AOILC-N, the variant beyond the paper: noise-aware W, one uncertainty block \
                 per channel, half steps once max |M| < 1 Nm."
            }
        }
    }
}

impl fmt::Display for LawName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A law name that is not in the registry.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown law {name:?}, expected one of: {}", LawName::NAMES.join(", "))]
pub struct UnknownLaw {
    /// The name given.
    pub name: String,
}

impl FromStr for LawName {
    type Err = UnknownLaw;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|l| l.as_str() == s)
            .ok_or_else(|| UnknownLaw { name: s.into() })
    }
}

impl Serialize for LawName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for LawName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = LawName;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "a law name, one of: {}", LawName::NAMES.join(", "))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<LawName, E> {
                v.parse().map_err(E::custom)
            }
        }
        d.deserialize_str(Visitor)
    }
}

impl JsonSchema for LawName {
    fn schema_name() -> String {
        "LawName".into()
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        let meta = |description: &str| {
            Some(Box::new(Metadata {
                description: Some(description.into()),
                ..Metadata::default()
            }))
        };
        let one_of = Self::ALL
            .into_iter()
            .map(|l| {
                Schema::Object(SchemaObject {
                    metadata: meta(l.description()),
                    instance_type: Some(InstanceType::String.into()),
                    enum_values: Some(vec![l.as_str().into()]),
                    ..SchemaObject::default()
                })
            })
            .collect();
        Schema::Object(SchemaObject {
            metadata: meta("Law names at the interface."),
            subschemas: Some(Box::new(SubschemaValidation {
                one_of: Some(one_of),
                ..SubschemaValidation::default()
            })),
            ..SchemaObject::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_round_trips_through_str_and_serde() {
        for law in LawName::ALL {
            assert_eq!(law.as_str().parse::<LawName>(), Ok(law));
            let json = serde_json::to_string(&law).unwrap();
            assert_eq!(json, format!("\"{}\"", law.as_str()));
            assert_eq!(serde_json::from_str::<LawName>(&json).unwrap(), law);
        }
        assert_eq!(LawName::NAMES.len(), LawName::ALL.len());
        assert_eq!(LawName::AoilcN.as_str(), "aoilc-n");
        assert_eq!(LawName::AoilcN.label(), "AOILC-N");
    }

    #[test]
    fn every_name_has_the_paper_parameters_of_that_law() {
        for law in LawName::ALL {
            assert_eq!(super::super::LawConfig::paper(law).kind(), law);
            assert_eq!(super::super::LawConfig::paper(law).build().kind(), law);
        }
        // AOILC-N's default noise is the simulated patients' measurement noise
        assert_eq!(
            super::super::AOILC_N_NOISE,
            crate::plant::SimulationOptions::default().noise
        );
    }

    #[test]
    fn an_unknown_name_is_refused_with_the_valid_ones() {
        let e = "aoilc_n".parse::<LawName>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown law \"aoilc_n\", expected one of: ptype, hoilc, noilc, roilc, aoilc, aoilc-n"
        );
        let e = serde_json::from_str::<LawName>("\"AOILC\"").unwrap_err();
        assert!(e.to_string().contains("expected one of: ptype"), "{e}");
        assert!(serde_json::from_str::<LawName>("3").is_err());
    }
}
