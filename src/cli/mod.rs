pub mod bench;
pub mod cubemap;
pub mod info;
