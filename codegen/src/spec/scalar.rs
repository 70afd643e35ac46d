//! model.yaml's numbers: a YAML number or a constant expression (`pi/16`), and a weight
//! that may be `free`.

use std::fmt;

use serde::Deserialize;
use serde::de::{self, Deserializer, Visitor};

/// A number or a constant expression such as `pi/16` (see [`crate::expr`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Scalar {
    /// A YAML number.
    Number(f64),
    /// A YAML string, evaluated as an expression.
    Expr(String),
}

impl<'de> Deserialize<'de> for Scalar {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Scalar;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number or an expression string such as `pi/16`")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Scalar, E> {
                Ok(Scalar::Number(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Scalar, E> {
                Ok(Scalar::Number(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Scalar, E> {
                Ok(Scalar::Number(v as f64))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Scalar, E> {
                Ok(Scalar::Expr(v.to_owned()))
            }
        }
        d.deserialize_any(V)
    }
}

/// A weight: a number, or `free` (or `~`) for a dimension the cost does not weigh.
#[derive(Debug, Clone, PartialEq)]
pub enum RawWeight {
    /// A weight value.
    Value(Scalar),
    /// A free dimension.
    Free,
}

impl<'de> Deserialize<'de> for RawWeight {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = RawWeight;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number, an expression string, or `free`")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<RawWeight, E> {
                Ok(RawWeight::Value(Scalar::Number(v)))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<RawWeight, E> {
                Ok(RawWeight::Value(Scalar::Number(v as f64)))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<RawWeight, E> {
                Ok(RawWeight::Value(Scalar::Number(v as f64)))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<RawWeight, E> {
                Ok(if v == "free" {
                    RawWeight::Free
                } else {
                    RawWeight::Value(Scalar::Expr(v.to_owned()))
                })
            }
            fn visit_unit<E: de::Error>(self) -> Result<RawWeight, E> {
                Ok(RawWeight::Free)
            }
            fn visit_none<E: de::Error>(self) -> Result<RawWeight, E> {
                Ok(RawWeight::Free)
            }
        }
        d.deserialize_any(V)
    }
}
