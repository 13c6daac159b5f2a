//! What the report's tests share.

#![allow(dead_code)]

pub mod synthetic;
