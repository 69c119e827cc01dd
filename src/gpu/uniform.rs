//! Kernel parameter structs whose layout is checked against their WGSL.
//!
//! A `Params` struct is plain data uploaded byte for byte into the WGSL
//! uniform at binding 0, so its fields must sit where the shader's
//! members do. [`uniform!`](crate::uniform) declares such a struct and
//! records each field's name, offset and scalar kind; the registry compares them with
//! naga's layout of the shader's struct when it builds the pipeline, so a
//! slip (a field missing, moved, of another kind, or padded differently) is an error that
//! names the field, not wrong numbers.

/// Field names, byte offsets and scalar kinds of a parameter struct, in declared order.
pub trait UniformLayout {
    const FIELDS: &'static [(&'static str, usize, Option<naga::ScalarKind>)];
}

/// The scalar a field is made of (an array's element's), to compare with
/// the shader member's; `None` for nested structs, which are not compared.
pub trait Leaf {
    const KIND: Option<naga::ScalarKind>;
}

impl Leaf for u32 {
    const KIND: Option<naga::ScalarKind> = Some(naga::ScalarKind::Uint);
}

impl Leaf for i32 {
    const KIND: Option<naga::ScalarKind> = Some(naga::ScalarKind::Sint);
}

impl Leaf for f32 {
    const KIND: Option<naga::ScalarKind> = Some(naga::ScalarKind::Float);
}

impl<T: Leaf, const N: usize> Leaf for [T; N] {
    const KIND: Option<naga::ScalarKind> = T::KIND;
}

/// The scalar a shader type is made of; `None` for structs.
fn leaf(module: &naga::Module, ty: naga::Handle<naga::Type>) -> Option<naga::ScalarKind> {
    use naga::TypeInner as T;
    match &module.types[ty].inner {
        T::Scalar(s) | T::Vector { scalar: s, .. } | T::Matrix { scalar: s, .. } | T::Atomic(s) => Some(s.kind),
        T::Array { base, .. } => leaf(module, *base),
        _ => None,
    }
}

/// Declares a `#[repr(C)]` plain-data parameter struct (the attributes
/// given are kept) and its [`UniformLayout`]. Fields whose names start
/// with `_` are padding, on either side, and are not compared.
#[macro_export]
macro_rules! uniform {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $( $(#[$fmeta:meta])* $fvis:vis $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(C)]
        $vis struct $name {
            $( $(#[$fmeta])* $fvis $field : $ty ),*
        }

        impl $crate::gpu::uniform::UniformLayout for $name {
            const FIELDS: &'static [(&'static str, usize, Option<naga::ScalarKind>)] = &[ $( (
                stringify!($field),
                ::core::mem::offset_of!($name, $field),
                <$ty as $crate::gpu::uniform::Leaf>::KIND,
            ) ),* ];
        }

        impl $crate::gpu::uniform::Leaf for $name {
            const KIND: Option<naga::ScalarKind> = None;
        }
    };
}

/// Where the host's `Params` and the shader's uniform struct disagree, if they do.
pub fn mismatch<P: UniformLayout>(module: &naga::Module, ty: naga::Handle<naga::Type>) -> Option<String> {
    let host = std::mem::size_of::<P>();
    let naga::TypeInner::Struct { members, span } = &module.types[ty].inner else {
        return Some("the uniform at binding 0 is not a struct".into());
    };
    let shader = *span as usize;
    if host != shader {
        return Some(format!("the host's parameters are {host} bytes, the shader's uniform struct {shader}"));
    }
    let named: Vec<(&str, usize, Option<naga::ScalarKind>)> = P::FIELDS.iter().copied().filter(|(n, _, _)| !n.starts_with('_')).collect();
    for m in members {
        let name = m.name.as_deref().unwrap_or("");
        if name.starts_with('_') {
            continue;
        }
        // A host field of another name at the same place is the same field renamed.
        let host = named.iter().find(|(n, _, _)| *n == name).or_else(|| named.iter().find(|(_, off, _)| *off == m.offset as usize));
        let shader_kind = leaf(module, m.ty);
        match host {
            Some((n, off, _)) if *n == name && *off != m.offset as usize => {
                return Some(format!("`{name}` is at byte {} in the shader but at {off} on the host", m.offset));
            }
            Some((n, _, Some(kind))) if shader_kind.is_some_and(|k| k != *kind) => {
                return Some(format!("`{name}` is {:?} in the shader but the host's `{n}` is {kind:?}", shader_kind.unwrap()));
            }
            Some(_) => {}
            None => return Some(format!("the shader's `{name}` (byte {}) has no host field there", m.offset)),
        }
    }
    for (name, off, _) in named {
        // A shader padding member where the host has a field: that shader ignores it.
        if !members.iter().any(|m| m.offset as usize == off) {
            return Some(format!("the host's `{name}` (byte {off}) has no shader member there"));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::uniform! {
        #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
        struct Host {
            n: u32,
            scale: f32,
            _pad: [u32; 2],
            origin: [f32; 4],
        }
    }

    fn uniform(members: &str) -> (naga::Module, naga::Handle<naga::Type>) {
        let src = format!("struct P {{ {members} }}\n@group(0) @binding(0) var<uniform> params: P;\n@compute @workgroup_size(1) fn main() {{ _ = params.n; }}");
        let module = naga::front::wgsl::parse_str(&src).unwrap();
        let ty = module.global_variables.iter().next().unwrap().1.ty;
        (module, ty)
    }

    #[test]
    fn a_matching_struct_passes_and_each_slip_is_named() {
        let (m, t) = uniform("n: u32, scale: f32, origin: vec4<f32>,");
        assert_eq!(mismatch::<Host>(&m, t), None);
        // Padding the shader leaves implicit, and a member renamed in place, still match.
        let (m, t) = uniform("n: u32, s: f32, _a: u32, _b: u32, origin: vec4<f32>,");
        assert_eq!(mismatch::<Host>(&m, t), None);
        let (m, t) = uniform("n: u32, scale: f32, origin: vec4<f32>, extra: vec4<f32>,");
        assert!(mismatch::<Host>(&m, t).unwrap().contains("32 bytes, the shader's uniform struct 48"));
        let (m, t) = uniform("n: u32, scale: f32, _a: u32, origin: u32, more: vec4<f32>,");
        assert!(mismatch::<Host>(&m, t).unwrap().contains("`origin` is at byte 12"), "{:?}", mismatch::<Host>(&m, t));
        let (m, t) = uniform("n: u32, origin: vec4<f32>,");
        assert!(mismatch::<Host>(&m, t).is_some());
        // The same bytes read as another kind of number.
        let (m, t) = uniform("n: u32, scale: u32, origin: vec4<f32>,");
        assert!(mismatch::<Host>(&m, t).unwrap().contains("`scale` is Uint in the shader but the host's `scale` is Float"));
        let (m, t) = uniform("n: u32, scale: f32, origin: vec4<i32>,");
        assert!(mismatch::<Host>(&m, t).is_some());
    }
}
