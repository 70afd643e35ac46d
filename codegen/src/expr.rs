//! Constant scalar expressions in `model.yaml` (`pi/16`, `asin(2/sqrt(5))`, `L1 + L2`).
//!
//! Grammar (usual precedence, `^` right-associative):
//! `expr := term (('+'|'-') term)*`, `term := unary (('*'|'/') unary)*`,
//! `unary := ('-'|'+') unary | power`, `power := atom ('^' unary)?`,
//! `atom := number | name | name '(' expr ')' | '(' expr ')'`.
//! Names are `pi`, `e` and the model's parameters; functions are `sqrt`, `sin`,
//! `cos`, `tan`, `asin`, `acos`, `atan`, `exp`, `ln`, `abs`.

use std::collections::BTreeMap;

/// Evaluates `src` with the named constants `vars` (`pi` and `e` are always known).
///
/// # Errors
/// A message naming the offending token and its character offset, or a non-finite result.
pub fn eval(src: &str, vars: &BTreeMap<String, f64>) -> Result<f64, String> {
    let mut p = Parser {
        s: src.as_bytes(),
        i: 0,
        vars,
    };
    let v = p.expr()?;
    p.skip_ws();
    if p.i != p.s.len() {
        return Err(format!("unexpected `{}` at offset {}", &src[p.i..], p.i));
    }
    if !v.is_finite() {
        return Err(format!("`{src}` evaluates to {v}, not a finite number"));
    }
    Ok(v)
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
    vars: &'a BTreeMap<String, f64>,
}

impl Parser<'_> {
    fn skip_ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_ws();
        self.s.get(self.i).copied()
    }

    fn expr(&mut self) -> Result<f64, String> {
        let mut v = self.term()?;
        while let Some(c @ (b'+' | b'-')) = self.peek() {
            self.i += 1;
            let r = self.term()?;
            v = if c == b'+' { v + r } else { v - r };
        }
        Ok(v)
    }

    fn term(&mut self) -> Result<f64, String> {
        let mut v = self.unary()?;
        while let Some(c @ (b'*' | b'/')) = self.peek() {
            self.i += 1;
            let r = self.unary()?;
            v = if c == b'*' { v * r } else { v / r };
        }
        Ok(v)
    }

    fn unary(&mut self) -> Result<f64, String> {
        match self.peek() {
            Some(b'-') => {
                self.i += 1;
                Ok(-self.unary()?)
            }
            Some(b'+') => {
                self.i += 1;
                self.unary()
            }
            _ => self.power(),
        }
    }

    fn power(&mut self) -> Result<f64, String> {
        let base = self.atom()?;
        if self.peek() == Some(b'^') {
            self.i += 1;
            let exp = self.unary()?;
            return Ok(base.powf(exp));
        }
        Ok(base)
    }

    fn atom(&mut self) -> Result<f64, String> {
        let start = self.i;
        match self.peek() {
            Some(b'(') => {
                self.i += 1;
                let v = self.expr()?;
                self.expect_close()?;
                Ok(v)
            }
            Some(c) if c.is_ascii_digit() || c == b'.' => {
                let begin = self.i;
                while self.i < self.s.len()
                    && (self.s[self.i].is_ascii_digit()
                        || self.s[self.i] == b'.'
                        || ((self.s[self.i] == b'e' || self.s[self.i] == b'E')
                            && self.i + 1 < self.s.len()
                            && (self.s[self.i + 1].is_ascii_digit()
                                || self.s[self.i + 1] == b'-'
                                || self.s[self.i + 1] == b'+'))
                        || ((self.s[self.i] == b'-' || self.s[self.i] == b'+')
                            && matches!(self.s[self.i - 1], b'e' | b'E')))
                {
                    self.i += 1;
                }
                let text = String::from_utf8_lossy(&self.s[begin..self.i]);
                text.parse::<f64>()
                    .map_err(|_| format!("bad number `{text}` at offset {begin}"))
            }
            Some(c) if c.is_ascii_alphabetic() || c == b'_' => {
                let begin = self.i;
                while self.i < self.s.len()
                    && (self.s[self.i].is_ascii_alphanumeric() || self.s[self.i] == b'_')
                {
                    self.i += 1;
                }
                let name = String::from_utf8_lossy(&self.s[begin..self.i]).into_owned();
                if self.peek() == Some(b'(') {
                    self.i += 1;
                    let arg = self.expr()?;
                    self.expect_close()?;
                    return apply(&name, arg).ok_or_else(|| {
                        format!(
                            "unknown function `{name}` at offset {begin} (known: sqrt, sin, cos, tan, asin, acos, atan, exp, ln, abs)"
                        )
                    });
                }
                match name.as_str() {
                    "pi" => Ok(std::f64::consts::PI),
                    "e" => Ok(std::f64::consts::E),
                    _ => self.vars.get(&name).copied().ok_or_else(|| {
                        let known: Vec<&str> = self.vars.keys().map(String::as_str).collect();
                        format!(
                            "unknown name `{name}` at offset {begin} (known: pi, e{}{})",
                            if known.is_empty() { "" } else { ", " },
                            known.join(", ")
                        )
                    }),
                }
            }
            Some(c) => Err(format!("unexpected `{}` at offset {start}", c as char)),
            None => Err("unexpected end of expression".to_owned()),
        }
    }

    fn expect_close(&mut self) -> Result<(), String> {
        if self.peek() == Some(b')') {
            self.i += 1;
            Ok(())
        } else {
            Err(format!("expected `)` at offset {}", self.i))
        }
    }
}

fn apply(name: &str, x: f64) -> Option<f64> {
    Some(match name {
        "sqrt" => x.sqrt(),
        "sin" => x.sin(),
        "cos" => x.cos(),
        "tan" => x.tan(),
        "asin" => x.asin(),
        "acos" => x.acos(),
        "atan" => x.atan(),
        "exp" => x.exp(),
        "ln" => x.ln(),
        "abs" => x.abs(),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(s: &str) -> Result<f64, String> {
        let mut vars = BTreeMap::new();
        vars.insert("L1".to_owned(), 2.0);
        eval(s, &vars)
    }

    #[test]
    fn precedence_and_functions() {
        assert_eq!(ev("1 + 2 * 3"), Ok(7.0));
        assert_eq!(ev("-2^2"), Ok(-4.0));
        assert_eq!(ev("2^3^2"), Ok(512.0));
        assert_eq!(ev("(1 + 2) * 3"), Ok(9.0));
        assert_eq!(ev("pi/16"), Ok(std::f64::consts::PI / 16.0));
        assert_eq!(ev("L1 * sqrt(4)"), Ok(4.0));
        assert_eq!(ev("1.5e-3 * 2"), Ok(3e-3));
        assert_eq!(
            ev("pi/2 + asin(2/sqrt(5))"),
            Ok(std::f64::consts::FRAC_PI_2 + (2.0 / 5f64.sqrt()).asin())
        );
    }

    #[test]
    fn errors_name_the_token() {
        assert!(ev("foo").unwrap_err().contains("unknown name `foo`"));
        assert!(
            ev("cosh(1)")
                .unwrap_err()
                .contains("unknown function `cosh`")
        );
        assert!(ev("1 +").unwrap_err().contains("end of expression"));
        assert!(ev("(1").unwrap_err().contains("expected `)`"));
        assert!(ev("1 2").unwrap_err().contains("unexpected `2`"));
        assert!(ev("1/0").unwrap_err().contains("not a finite"));
        assert!(ev("asin(2)").unwrap_err().contains("not a finite"));
    }
}
