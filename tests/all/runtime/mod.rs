//! Integration tests of the skill runtime, one module per concern (wasmtime's layout):
//! argument validation, fault containment, capability grants, pack loading.

mod common;
mod faults;
mod grants;
mod loading;
mod validation;
