//! Objects stay objects: a [`serde::Deserializer`] adapter that refuses a JSON array where
//! the type expects an object.
//!
//! serde's derived `Deserialize` for a struct also accepts its fields by position (`visit_seq`,
//! meant for formats without field names), and serde_json offers it an array when one is
//! given. For this product's interfaces that is a hole: `PUT .../prescription` with `[]`
//! reset a prescription to its defaults, and `["pause"]` decoded as a control (an internally
//! tagged enum takes its tag from an array's first element). [`ObjectsOnly`] wraps the
//! format's deserializer and every deserializer it hands down (map values, sequence
//! elements, options, newtypes, enum variants), so that:
//!
//! - a struct or a struct variant (`deserialize_struct`, `struct_variant`) refuses an array
//!   at any depth;
//! - the root value refuses an array unless its type asks for a sequence
//!   (`deserialize_seq`, `deserialize_tuple`): an internally tagged enum reads its root
//!   through `deserialize_any`;
//! - below the root, self-describing positions (`deserialize_any`: an untagged enum such as
//!   "a number or a list") keep their arrays.
//!
//! Its limit: serde decodes an internally tagged or untagged enum (and `flatten`) by
//! buffering the value and reading it through a deserializer of its own, which this adapter
//! does not reach. A struct nested inside such a variant, or such an enum below the root,
//! would take an array again. No type the interfaces decode has either today (`Control`'s
//! variants hold numbers, names and lists; `PerChannel` is a number or a list); a new one
//! must be decoded through a plain struct or come with a test.

use std::fmt;

use serde::de::{
    self, DeserializeSeed, Deserializer, EnumAccess, MapAccess, SeqAccess, Unexpected,
    VariantAccess, Visitor,
};

/// A deserializer that refuses arrays where objects are expected (module docs).
pub struct ObjectsOnly<D> {
    inner: D,
    root: bool,
}

impl<D> ObjectsOnly<D> {
    /// Wraps the deserializer of a whole document.
    pub fn root(inner: D) -> Self {
        Self { inner, root: true }
    }

    fn nested(inner: D) -> Self {
        Self { inner, root: false }
    }
}

/// Whether a visitor may receive a sequence as it is.
#[derive(Clone, Copy)]
enum Seq {
    Allowed,
    /// Refused: the type expects an object.
    Refused,
}

/// A visitor whose nested accesses are wrapped in turn.
struct Wrap<V> {
    inner: V,
    seq: Seq,
}

impl<V> Wrap<V> {
    fn new(inner: V, seq: Seq) -> Self {
        Self { inner, seq }
    }
}

macro_rules! forward_deserialize {
    ($($method:ident),* $(,)?) => {$(
        fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
            self.inner.$method(Wrap::new(visitor, Seq::Allowed))
        }
    )*};
}

impl<'de, D: Deserializer<'de>> Deserializer<'de> for ObjectsOnly<D> {
    type Error = D::Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        let seq = if self.root {
            Seq::Refused
        } else {
            Seq::Allowed
        };
        self.inner.deserialize_any(Wrap::new(visitor, seq))
    }

    forward_deserialize!(
        deserialize_bool,
        deserialize_i8,
        deserialize_i16,
        deserialize_i32,
        deserialize_i64,
        deserialize_i128,
        deserialize_u8,
        deserialize_u16,
        deserialize_u32,
        deserialize_u64,
        deserialize_u128,
        deserialize_f32,
        deserialize_f64,
        deserialize_char,
        deserialize_str,
        deserialize_string,
        deserialize_bytes,
        deserialize_byte_buf,
        deserialize_option,
        deserialize_unit,
        deserialize_seq,
        deserialize_map,
        deserialize_identifier,
        deserialize_ignored_any,
    );

    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        self.inner
            .deserialize_unit_struct(name, Wrap::new(visitor, Seq::Allowed))
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        // the newtype's content is at the same position: a root stays a root
        let root = self.root;
        self.inner.deserialize_newtype_struct(
            name,
            Wrap::new(visitor, if root { Seq::Refused } else { Seq::Allowed }),
        )
    }

    fn deserialize_tuple<V: Visitor<'de>>(
        self,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        self.inner
            .deserialize_tuple(len, Wrap::new(visitor, Seq::Allowed))
    }

    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        self.inner
            .deserialize_tuple_struct(name, len, Wrap::new(visitor, Seq::Allowed))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        self.inner
            .deserialize_struct(name, fields, Wrap::new(visitor, Seq::Refused))
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        name: &'static str,
        variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        self.inner
            .deserialize_enum(name, variants, Wrap::new(visitor, Seq::Allowed))
    }

    fn is_human_readable(&self) -> bool {
        self.inner.is_human_readable()
    }
}

macro_rules! forward_visit {
    ($($method:ident: $ty:ty),* $(,)?) => {$(
        fn $method<E: de::Error>(self, v: $ty) -> Result<Self::Value, E> {
            self.inner.$method(v)
        }
    )*};
}

impl<'de, V: Visitor<'de>> Visitor<'de> for Wrap<V> {
    type Value = V::Value;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.inner.expecting(f)
    }

    forward_visit!(
        visit_bool: bool,
        visit_i8: i8,
        visit_i16: i16,
        visit_i32: i32,
        visit_i64: i64,
        visit_i128: i128,
        visit_u8: u8,
        visit_u16: u16,
        visit_u32: u32,
        visit_u64: u64,
        visit_u128: u128,
        visit_f32: f32,
        visit_f64: f64,
        visit_char: char,
        visit_str: &str,
        visit_borrowed_str: &'de str,
        visit_string: String,
        visit_bytes: &[u8],
        visit_borrowed_bytes: &'de [u8],
        visit_byte_buf: Vec<u8>,
    );

    fn visit_none<E: de::Error>(self) -> Result<Self::Value, E> {
        self.inner.visit_none()
    }

    fn visit_unit<E: de::Error>(self) -> Result<Self::Value, E> {
        self.inner.visit_unit()
    }

    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        self.inner.visit_some(ObjectsOnly::nested(d))
    }

    fn visit_newtype_struct<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        let d = match self.seq {
            Seq::Refused => ObjectsOnly::root(d),
            Seq::Allowed => ObjectsOnly::nested(d),
        };
        self.inner.visit_newtype_struct(d)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Self::Value, A::Error> {
        match self.seq {
            Seq::Refused => Err(de::Error::invalid_type(Unexpected::Seq, &self)),
            Seq::Allowed => self.inner.visit_seq(Nested(seq)),
        }
    }

    fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
        self.inner.visit_map(Nested(map))
    }

    fn visit_enum<A: EnumAccess<'de>>(self, data: A) -> Result<Self::Value, A::Error> {
        self.inner.visit_enum(Nested(data))
    }
}

/// A seed, sequence, map or enum access whose deserializers are wrapped.
struct Nested<T>(T);

impl<'de, S: DeserializeSeed<'de>> DeserializeSeed<'de> for Nested<S> {
    type Value = S::Value;

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        self.0.deserialize(ObjectsOnly::nested(d))
    }
}

impl<'de, A: SeqAccess<'de>> SeqAccess<'de> for Nested<A> {
    type Error = A::Error;

    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, Self::Error> {
        self.0.next_element_seed(Nested(seed))
    }

    fn size_hint(&self) -> Option<usize> {
        self.0.size_hint()
    }
}

impl<'de, A: MapAccess<'de>> MapAccess<'de> for Nested<A> {
    type Error = A::Error;

    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, Self::Error> {
        self.0.next_key_seed(Nested(seed))
    }

    fn next_value_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<T::Value, Self::Error> {
        self.0.next_value_seed(Nested(seed))
    }

    fn size_hint(&self) -> Option<usize> {
        self.0.size_hint()
    }
}

impl<'de, A: EnumAccess<'de>> EnumAccess<'de> for Nested<A> {
    type Error = A::Error;
    type Variant = Nested<A::Variant>;

    fn variant_seed<T: DeserializeSeed<'de>>(
        self,
        seed: T,
    ) -> Result<(T::Value, Self::Variant), Self::Error> {
        let (value, variant) = self.0.variant_seed(Nested(seed))?;
        Ok((value, Nested(variant)))
    }
}

impl<'de, A: VariantAccess<'de>> VariantAccess<'de> for Nested<A> {
    type Error = A::Error;

    fn unit_variant(self) -> Result<(), Self::Error> {
        self.0.unit_variant()
    }

    fn newtype_variant_seed<T: DeserializeSeed<'de>>(
        self,
        seed: T,
    ) -> Result<T::Value, Self::Error> {
        self.0.newtype_variant_seed(Nested(seed))
    }

    fn tuple_variant<V: Visitor<'de>>(
        self,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        self.0.tuple_variant(len, Wrap::new(visitor, Seq::Allowed))
    }

    fn struct_variant<V: Visitor<'de>>(
        self,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        self.0
            .struct_variant(fields, Wrap::new(visitor, Seq::Refused))
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use crate::protocol::decode_strict;

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        a: f64,
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Outer {
        inner: Inner,
        list: Vec<Inner>,
        maybe: Option<Inner>,
        #[serde(default)]
        either: Option<NumberOrList>,
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(untagged)]
    enum NumberOrList {
        Number(f64),
        List(Vec<f64>),
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(tag = "action", rename_all = "snake_case", deny_unknown_fields)]
    enum Tagged {
        Stop {},
        Go { speed: f64 },
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(rename_all = "snake_case", deny_unknown_fields)]
    enum External {
        Move { to: f64 },
    }

    const GOOD: &str =
        r#"{"inner": {"a": 1}, "list": [{"a": 2}], "maybe": {"a": 3}, "either": [1, 2]}"#;

    /// Objects decode as before, and the arrays a type asks for (a list, an untagged "number
    /// or list") stay arrays.
    #[test]
    fn objects_and_wanted_arrays_decode() {
        let o: Outer = decode_strict(GOOD.as_bytes()).unwrap();
        assert_eq!(o.list, vec![Inner { a: 2.0 }]);
        assert_eq!(o.either, Some(NumberOrList::List(vec![1.0, 2.0])));
        let v: Vec<Inner> = decode_strict(br#"[{"a": 1}]"#).unwrap();
        assert_eq!(v.len(), 1);
        let t: Tagged = decode_strict(br#"{"action": "go", "speed": 2}"#).unwrap();
        assert_eq!(t, Tagged::Go { speed: 2.0 });
        let e: External = decode_strict(br#"{"move": {"to": 1}}"#).unwrap();
        assert_eq!(e, External::Move { to: 1.0 });
    }

    /// An array in place of an object is refused wherever it stands: the root, a field, an
    /// element of a list, an option, an internally tagged enum, a struct variant; the path
    /// of the offending value is named.
    #[test]
    fn an_array_for_an_object_is_refused_at_any_depth() {
        let cases: &[(&str, &str)] = &[
            (r#"[{"a": 1}, [], null]"#, ""),
            (r#"{"inner": [1], "list": [], "maybe": null}"#, "inner"),
            (
                r#"{"inner": {"a": 1}, "list": [[2]], "maybe": null}"#,
                "list[0]",
            ),
            (r#"{"inner": {"a": 1}, "list": [], "maybe": [3]}"#, "maybe"),
            (r#"{"inner": {"a": 1}, "list": [], "maybe": []}"#, "maybe"),
        ];
        for (text, path) in cases {
            let e = decode_strict::<Outer>(text.as_bytes()).unwrap_err();
            assert_eq!(e.path, *path, "{text}: {e}");
            assert!(e.message.contains("sequence"), "{text}: {e}");
        }
        for text in [r#"["stop"]"#, r#"["go", 2]"#, "[]"] {
            assert!(decode_strict::<Tagged>(text.as_bytes()).is_err(), "{text}");
        }
        assert!(decode_strict::<External>(br#"{"move": [1]}"#).is_err());
        assert!(decode_strict::<Inner>(b"[]").is_err());
    }
}
