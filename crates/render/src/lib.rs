//! `render`: a perspective camera and a small software rasteriser that draws the cloth
//! scene (floor, two-sided cloth, picker spheres) into RGB images. No physics inside.
