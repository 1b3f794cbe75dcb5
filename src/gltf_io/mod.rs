//! glTF 2.0 (GLB or `.gltf` with embedded `data:` buffers) and Wavefront OBJ, bytes in,
//! rig model out, and the GLB writer.
