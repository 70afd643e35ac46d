//! `qp_layout! { name = T, nx = 5, nu = 3, horizon = 30, ... }`: the syntax.

use proc_macro2::Span;
use syn::parse::{Parse, ParseStream};
use syn::punctuated::Punctuated;
use syn::{Ident, Token};

/// One `key = value` argument, kept with its spans for diagnostics.
pub struct Arg {
    /// The key.
    pub key: Ident,
    /// The value.
    pub value: Value,
}

/// The right-hand side of an argument.
pub enum Value {
    /// An identifier (`ThreeLinkQp`, `ellipsoid`, `true`).
    Ident(Ident),
    /// An integer or other literal (checked in `validate`).
    Lit(syn::Lit),
    /// A bracketed list of literals (`[2, 3, 4]`).
    List(Span, Vec<syn::Lit>),
    /// A negative literal, e.g. `-1`: always an error, kept for its span.
    Negative(Span),
}

impl Value {
    /// Where the value is.
    pub fn span(&self) -> Span {
        match self {
            Value::Ident(i) => i.span(),
            Value::Lit(l) => l.span(),
            Value::List(s, _) | Value::Negative(s) => *s,
        }
    }
}

/// All arguments of one invocation, in source order.
pub struct Input {
    /// The arguments.
    pub args: Vec<Arg>,
}

impl Parse for Arg {
    fn parse(input: ParseStream<'_>) -> syn::Result<Self> {
        let key: Ident = input.parse()?;
        input.parse::<Token![=]>()?;
        let value = if input.peek(syn::token::Bracket) {
            let content;
            let br = syn::bracketed!(content in input);
            let items: Punctuated<syn::Lit, Token![,]> =
                content.parse_terminated(syn::Lit::parse, Token![,])?;
            Value::List(br.span.join(), items.into_iter().collect())
        } else if input.peek(Token![-]) {
            let minus: Token![-] = input.parse()?;
            let lit: syn::Lit = input.parse()?;
            Value::Negative(minus.span.join(lit.span()).unwrap_or(minus.span))
        } else if input.peek(syn::Lit) {
            Value::Lit(input.parse()?)
        } else {
            Value::Ident(input.call(syn::ext::IdentExt::parse_any)?)
        };
        Ok(Arg { key, value })
    }
}

impl Parse for Input {
    fn parse(input: ParseStream<'_>) -> syn::Result<Self> {
        let args: Punctuated<Arg, Token![,]> = Punctuated::parse_terminated(input)?;
        Ok(Input {
            args: args.into_iter().collect(),
        })
    }
}
