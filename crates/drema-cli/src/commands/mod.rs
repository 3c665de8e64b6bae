//! One module per command (or command group); `main.rs` dispatches to them. They share
//! `crate::report` (progress bars, atomic writes, the exit rule) and otherwise import nothing from
//! each other except where one command runs another (`generate` on the sample runs `sample` and
//! `build`; `sample` records with `tasks`).

pub(crate) mod bench;
pub(crate) mod build;
pub(crate) mod generate;
pub(crate) mod import;
pub(crate) mod inspect;
pub(crate) mod render;
pub(crate) mod robot;
pub(crate) mod sample;
pub(crate) mod tasks;
