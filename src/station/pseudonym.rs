//! The form a clinic gives its patient pseudonyms ([`PseudonymRule`], `[dashboard.pseudonym]`
//! in the service configuration): a regular expression and the same rule in words. The
//! default, one or two capital letters, a hyphen and one to eight digits (`P-0042`), cannot
//! hold a name or a birth date with a name. Every rule also keeps the base form of
//! [`super::check_pseudonym`] (1-32 characters of `[A-Za-z0-9_-]` with a digit), so no
//! configured pattern admits a name with spaces.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::check_pseudonym;

/// The default pattern.
pub const DEFAULT_PSEUDONYM_PATTERN: &str = "^[A-Z]{1,2}-[0-9]{1,8}$";
/// The default pattern in words.
pub const DEFAULT_PSEUDONYM_HINT: &str =
    "one or two capital letters, a hyphen and one to eight digits, e.g. P-0042";

/// `pattern` matching whole pseudonyms, whatever their case: pseudonyms are registered in
/// their canonical form ([`super::canonical_pseudonym`]), so `p-0042` is `P-0042`.
fn anchored(pattern: &str) -> Result<regex::Regex, regex::Error> {
    regex::RegexBuilder::new(&format!("^(?:{pattern})$"))
        .case_insensitive(true)
        .build()
}

/// A pseudonym pattern and its description, checked when a patient is registered.
#[derive(Debug, Clone)]
pub struct PseudonymRule {
    pattern: regex::Regex,
    hint: String,
}

impl PseudonymRule {
    /// The rule of `pattern` (a regular expression the whole pseudonym must match) described
    /// as `hint`; refused if it does not compile.
    pub fn new(pattern: &str, hint: &str) -> Result<Self, String> {
        // the whole pseudonym must match, whether the clinic anchored its pattern or not
        let pattern = anchored(pattern).map_err(|e| format!("pseudonym pattern: {e}"))?;
        Ok(Self {
            pattern,
            hint: hint.to_string(),
        })
    }

    /// The rule in words.
    pub fn hint(&self) -> &str {
        &self.hint
    }

    /// Whether `p` may be registered: the base form and the clinic's pattern, the refusal
    /// saying the rule in words.
    pub fn check(&self, p: &str) -> Result<(), String> {
        if check_pseudonym(p).is_ok() && self.pattern.is_match(p) {
            return Ok(());
        }
        Err(format!(
            "{p:?} is not a pseudonym: use {} (never a name or a birth date)",
            self.hint
        ))
    }
}

impl Default for PseudonymRule {
    fn default() -> Self {
        Self {
            pattern: anchored(DEFAULT_PSEUDONYM_PATTERN).expect("the default compiles"),
            hint: DEFAULT_PSEUDONYM_HINT.into(),
        }
    }
}

impl PartialEq for PseudonymRule {
    fn eq(&self, other: &Self) -> bool {
        self.pattern.as_str() == other.pattern.as_str() && self.hint == other.hint
    }
}

/// `[dashboard.pseudonym]`: `pattern` and `hint`, both required when the table is given.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuleText {
    pattern: String,
    hint: String,
}

impl Serialize for PseudonymRule {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let anchored = self.pattern.as_str();
        let pattern = anchored
            .strip_prefix("^(?:")
            .and_then(|p| p.strip_suffix(")$"))
            .unwrap_or(anchored);
        RuleText {
            pattern: pattern.to_string(),
            hint: self.hint.clone(),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for PseudonymRule {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let t = RuleText::deserialize(d)?;
        Self::new(&t.pattern, &t.hint).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_refuses_names_and_a_clinic_pattern_applies() {
        let rule = PseudonymRule::default();
        // any case: `p-0042` is registered as `P-0042`
        for ok in ["P-0042", "KH-17", "P-1", "p-0042"] {
            assert!(rule.check(ok).is_ok(), "{ok}");
        }
        for bad in [
            "Anna Schmidt",
            "Anna-Schmidt-1950",
            "ANNA-1950",
            "P0042",
            "",
        ] {
            let e = rule.check(bad).unwrap_err();
            assert!(e.contains("one or two capital letters"), "{bad}: {e}");
        }
        let clinic = PseudonymRule::new("^RH[0-9]{5}$", "RH and five digits").unwrap();
        assert!(clinic.check("RH12345").is_ok());
        // a pattern the clinic did not anchor still matches the whole pseudonym
        let loose = PseudonymRule::new("RH[0-9]{5}", "RH and five digits").unwrap();
        assert!(loose.check("RH12345").is_ok() && loose.check("RH123456").is_err());
        assert!(clinic
            .check("P-0042")
            .unwrap_err()
            .contains("RH and five digits"));
        // the base form holds under any pattern: no spaces, a digit
        let wide = PseudonymRule::new(".*", "anything").unwrap();
        assert!(wide.check("Anna Schmidt").is_err());
        assert!(wide.check("station-7_b").is_ok(), "the base form alone");
        assert!(PseudonymRule::new("(", "broken").is_err());
    }
}
