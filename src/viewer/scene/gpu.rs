//! Draws the 3-D scene with wgpu.
//!
//! [`SceneRenderer`] renders into a colour and depth target of its own (egui's render pass has no depth buffer),
//! only when what it shows changed; inside egui's render pass [`SceneCallback::paint`] copies that image into
//! the panel with two triangles over its rectangle. The same renderer writes PNG exports and runs the benchmark
//! on a device of its own ([`headless_device`]).

use super::{Overlay, OverlayVertex, SubmapMesh, TeachPoints};
use crate::figures::colormap;
use eframe::egui_wgpu;
use glam::{Mat4, Vec3};
use std::sync::Arc;
use wgpu::util::DeviceExt;

/// The offscreen image's format: sRGB bytes stored as they are (the colormaps' bytes land unchanged).
const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Background of the scene (sRGB).
const BACKGROUND: [f64; 3] = [0.11, 0.12, 0.14];

const SHADER: &str = r#"
struct Uniforms { view_proj: mat4x4<f32>, radar: vec4<f32>, light: vec4<f32> };
@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var lut: texture_2d<f32>;
@group(0) @binding(2) var lut_sampler: sampler;

struct MeshOut { @builtin(position) clip: vec4<f32>, @location(0) world: vec3<f32> };

@vertex fn vs_mesh(@location(0) position: vec3<f32>) -> MeshOut {
    var o: MeshOut;
    o.clip = u.view_proj * vec4<f32>(position, 1.0);
    o.world = position;
    return o;
}

@fragment fn fs_mesh(i: MeshOut) -> @location(0) vec4<f32> {
    // Flat shading: the triangle's normal from how its position changes across the screen.
    let n = normalize(cross(dpdx(i.world), dpdy(i.world)) + vec3<f32>(0.0, 0.0, 1e-9));
    let shade = 0.35 + 0.65 * abs(dot(n, u.light.xyz));
    var base = vec3<f32>(0.74, 0.74, 0.72);
    if (u.radar.w > 0.5) {
        let t = clamp(distance(i.world, u.radar.xyz) / u.light.w, 0.0, 1.0);
        base = textureSampleLevel(lut, lut_sampler, vec2<f32>(t, 0.5), 0.0).rgb;
    }
    return vec4<f32>(base * shade, 1.0);
}

struct OverlayOut { @builtin(position) clip: vec4<f32>, @location(0) colour: vec4<f32> };

@vertex fn vs_overlay(@location(0) position: vec3<f32>, @location(1) colour: vec4<f32>) -> OverlayOut {
    var o: OverlayOut;
    o.clip = u.view_proj * vec4<f32>(position, 1.0);
    o.colour = colour;
    return o;
}

@fragment fn fs_overlay(i: OverlayOut) -> @location(0) vec4<f32> {
    return i.colour;
}
"#;

const BLIT_SHADER: &str = r#"
struct Blit { origin: vec2<f32>, size: vec2<f32>, screen: vec2<f32>, decode: vec2<f32> };
@group(0) @binding(0) var<uniform> b: Blit;
@group(0) @binding(1) var image: texture_2d<f32>;

// Two triangles over the image's rectangle of the screen: only its pixels are shaded (a software renderer
// shades every pixel a primitive covers, and the callback's clip rectangle is the whole scrolling panel).
@vertex fn vs_blit(@builtin(vertex_index) k: u32) -> @builtin(position) vec4<f32> {
    let corner = array<vec2<f32>, 6>(
        vec2<f32>(0.0, 0.0), vec2<f32>(1.0, 0.0), vec2<f32>(0.0, 1.0),
        vec2<f32>(0.0, 1.0), vec2<f32>(1.0, 0.0), vec2<f32>(1.0, 1.0),
    )[k];
    let px = b.origin + corner * b.size;
    return vec4<f32>(2.0 * px.x / b.screen.x - 1.0, 1.0 - 2.0 * px.y / b.screen.y, 0.0, 1.0);
}

fn to_linear(c: vec3<f32>) -> vec3<f32> {
    return select(pow((c + 0.055) / 1.055, vec3<f32>(2.4)), c / 12.92, c <= vec3<f32>(0.04045));
}

@fragment fn fs_blit(@builtin(position) p: vec4<f32>) -> @location(0) vec4<f32> {
    let px = vec2<i32>(floor(p.xy - b.origin));
    if (any(px < vec2<i32>(0)) || any(px >= vec2<i32>(b.size))) {
        discard;
    }
    let c = textureLoad(image, px, 0).rgb;
    return vec4<f32>(select(c, to_linear(c), b.decode.x > 0.5), 1.0);
}
"#;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Uniforms {
    view_proj: [[f32; 4]; 4],
    /// Radar position, w: colour by range.
    radar: [f32; 4],
    /// Light direction, w: the range colormap's far end, m.
    light: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct BlitUniforms {
    origin: [f32; 2],
    size: [f32; 2],
    /// The render target's size, px.
    screen: [f32; 2],
    decode: [f32; 2],
}

/// What one image of the scene depends on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    pub view_proj: Mat4,
    pub radar: Vec3,
    pub colour_by_range: bool,
    /// Image size, px.
    pub size: [u32; 2],
}

type VertexBuffer = (wgpu::Buffer, u32);

struct Target {
    size: [u32; 2],
    colour: wgpu::Texture,
    colour_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
}

struct Blit {
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    uniforms: wgpu::Buffer,
    bind_group: Option<wgpu::BindGroup>,
    decode: bool,
}

type MeshBuffers = (u64, wgpu::Buffer, wgpu::Buffer, u32);

/// The scene's pipelines, buffers and offscreen target on one device.
pub struct SceneRenderer {
    mesh_pipeline: wgpu::RenderPipeline,
    footprint_pipeline: wgpu::RenderPipeline,
    line_pipeline: wgpu::RenderPipeline,
    translucent_pipeline: wgpu::RenderPipeline,
    point_pipeline: wgpu::RenderPipeline,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    /// The mesh's id, its positions and indices, and the index count.
    mesh: Option<MeshBuffers>,
    /// The mesh drawn before it, kept on the GPU: the scene goes back and forth between its meshes at rest and
    /// while moving.
    previous_mesh: Option<MeshBuffers>,
    /// The overlay's id and its footprints, lines and discs (buffer, vertex count; None where empty).
    overlay: Option<(u64, [Option<VertexBuffer>; 3])>,
    /// The teach points' id and buffer.
    points: Option<(u64, Option<VertexBuffer>)>,
    target: Option<Target>,
    /// What the target holds: the view and the ids of the mesh, the overlay and the points.
    drawn: Option<(View, Option<u64>, u64, Option<u64>)>,
    blit: Option<Blit>,
    /// Images rendered so far (not blits of an unchanged one).
    pub renders: u64,
}

impl SceneRenderer {
    /// Pipelines on `device`; with `paint_format`, the blit into egui's render pass of that format too.
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, paint_format: Option<wgpu::TextureFormat>) -> SceneRenderer {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("drlisa scene"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let stages = wgpu::ShaderStages::VERTEX_FRAGMENT;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("drlisa scene"),
            entries: &[
                uniform_entry(0, stages),
                texture_entry(1, stages, true),
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: stages,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let uniforms = uniform_buffer::<Uniforms>(device, "drlisa scene uniforms");
        // The range colormap as a 256×1 texture: the mesh's "colour by range" matches the patch panel's colours.
        let lut: Vec<u8> = (0..256)
            .flat_map(|i| {
                let [r, g, b] = colormap::range(i as f32 / 255.0);
                [r, g, b, 255]
            })
            .collect();
        let lut = device.create_texture_with_data(
            queue,
            &wgpu::TextureDescriptor {
                label: Some("drlisa range colormap"),
                size: wgpu::Extent3d { width: 256, height: 1, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Rgba8Unorm,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            },
            wgpu::util::TextureDataOrder::LayerMajor,
            &lut,
        );
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("drlisa scene"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: uniforms.as_entire_binding() },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&lut.create_view(&Default::default())),
                },
                wgpu::BindGroupEntry { binding: 2, resource: wgpu::BindingResource::Sampler(&sampler) },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("drlisa scene"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let mesh_attributes = wgpu::vertex_attr_array![0 => Float32x3];
        let overlay_attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Unorm8x4];
        let pipeline =
            |vs: &str, fs: &str, attributes: &[wgpu::VertexAttribute], stride: usize, topology, blend, depth_write| {
                device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some(vs),
                    layout: Some(&pipeline_layout),
                    vertex: wgpu::VertexState {
                        module: &module,
                        entry_point: Some(vs),
                        compilation_options: Default::default(),
                        buffers: &[Some(wgpu::VertexBufferLayout {
                            array_stride: stride as u64,
                            step_mode: wgpu::VertexStepMode::Vertex,
                            attributes,
                        })],
                    },
                    primitive: wgpu::PrimitiveState { topology, cull_mode: None, ..Default::default() },
                    depth_stencil: Some(wgpu::DepthStencilState {
                        format: DEPTH_FORMAT,
                        depth_write_enabled: Some(depth_write),
                        depth_compare: Some(wgpu::CompareFunction::LessEqual),
                        stencil: Default::default(),
                        bias: Default::default(),
                    }),
                    multisample: Default::default(),
                    fragment: Some(wgpu::FragmentState {
                        module: &module,
                        entry_point: Some(fs),
                        compilation_options: Default::default(),
                        targets: &[Some(wgpu::ColorTargetState {
                            format: COLOUR_FORMAT,
                            blend,
                            write_mask: wgpu::ColorWrites::ALL,
                        })],
                    }),
                    multiview_mask: None,
                    cache: None,
                })
            };
        use wgpu::PrimitiveTopology::{LineList, PointList, TriangleList};
        let mesh_stride = std::mem::size_of::<[f32; 3]>();
        let overlay_stride = std::mem::size_of::<OverlayVertex>();
        let alpha = Some(wgpu::BlendState::ALPHA_BLENDING);
        SceneRenderer {
            mesh_pipeline: pipeline("vs_mesh", "fs_mesh", &mesh_attributes, mesh_stride, TriangleList, None, true),
            footprint_pipeline: pipeline(
                "vs_overlay",
                "fs_overlay",
                &overlay_attributes,
                overlay_stride,
                TriangleList,
                None,
                true,
            ),
            line_pipeline: pipeline(
                "vs_overlay",
                "fs_overlay",
                &overlay_attributes,
                overlay_stride,
                LineList,
                alpha,
                false,
            ),
            translucent_pipeline: pipeline(
                "vs_overlay",
                "fs_overlay",
                &overlay_attributes,
                overlay_stride,
                TriangleList,
                alpha,
                false,
            ),
            point_pipeline: pipeline(
                "vs_overlay",
                "fs_overlay",
                &overlay_attributes,
                overlay_stride,
                PointList,
                None,
                true,
            ),
            uniforms,
            bind_group,
            mesh: None,
            previous_mesh: None,
            overlay: None,
            points: None,
            target: None,
            drawn: None,
            blit: paint_format.map(|f| Blit::new(device, f)),
            renders: 0,
        }
    }

    /// Uploads the submap's triangles unless they are already on the GPU; None draws no mesh.
    pub fn set_mesh(&mut self, device: &wgpu::Device, mesh: Option<&SubmapMesh>) {
        let Some(mesh) = mesh else {
            self.mesh = None;
            return;
        };
        let id = mesh.id;
        if self.mesh.as_ref().is_some_and(|m| m.0 == id) {
            return;
        }
        if self.previous_mesh.as_ref().is_some_and(|m| m.0 == id) {
            std::mem::swap(&mut self.mesh, &mut self.previous_mesh);
            return;
        }
        // An empty mesh gets one-element buffers (wgpu refuses empty ones) and draws nothing.
        let (positions, indices): (&[[f32; 3]], &[u32]) =
            if mesh.indices.is_empty() { (&[[0.0; 3]], &[0]) } else { (&mesh.positions, &mesh.indices) };
        let buffer = |contents: &[u8], usage, label| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents, usage })
        };
        let vertices = buffer(bytemuck::cast_slice(positions), wgpu::BufferUsages::VERTEX, "drlisa submap");
        let index = buffer(bytemuck::cast_slice(indices), wgpu::BufferUsages::INDEX, "drlisa submap indices");
        self.previous_mesh = self.mesh.replace((id, vertices, index, mesh.indices.len() as u32));
    }

    /// Uploads the teach points unless they are already on the GPU; None draws none.
    pub fn set_points(&mut self, device: &wgpu::Device, points: Option<&TeachPoints>) {
        let Some(p) = points else {
            self.points = None;
            return;
        };
        if self.points.as_ref().is_some_and(|x| x.0 == p.id) {
            return;
        }
        let buffer = (!p.points.is_empty()).then(|| {
            let buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("drlisa teach points"),
                contents: bytemuck::cast_slice(&p.points),
                usage: wgpu::BufferUsages::VERTEX,
            });
            (buf, p.points.len() as u32)
        });
        self.points = Some((p.id, buffer));
    }

    /// Uploads the overlay unless `id` is already on the GPU.
    pub fn set_overlay(&mut self, device: &wgpu::Device, id: u64, o: &Overlay) {
        if self.overlay.as_ref().is_some_and(|x| x.0 == id) {
            return;
        }
        let upload = |v: &[OverlayVertex], label| {
            (!v.is_empty()).then(|| {
                let buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(label),
                    contents: bytemuck::cast_slice(v),
                    usage: wgpu::BufferUsages::VERTEX,
                });
                (buf, v.len() as u32)
            })
        };
        self.overlay = Some((
            id,
            [
                upload(&o.footprints, "drlisa footprints"),
                upload(&o.lines, "drlisa lines"),
                upload(&o.translucent, "drlisa discs"),
            ],
        ));
    }

    fn target(&mut self, device: &wgpu::Device, size: [u32; 2]) -> &Target {
        if self.target.as_ref().is_none_or(|t| t.size != size) {
            let extent = wgpu::Extent3d { width: size[0], height: size[1], depth_or_array_layers: 1 };
            let texture = |format, usage, label| {
                device.create_texture(&wgpu::TextureDescriptor {
                    label: Some(label),
                    size: extent,
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage,
                    view_formats: &[],
                })
            };
            use wgpu::TextureUsages as U;
            let colour =
                texture(COLOUR_FORMAT, U::RENDER_ATTACHMENT | U::TEXTURE_BINDING | U::COPY_SRC, "drlisa scene");
            let depth = texture(DEPTH_FORMAT, U::RENDER_ATTACHMENT, "drlisa scene depth");
            let colour_view = colour.create_view(&Default::default());
            if let Some(b) = &mut self.blit {
                b.bind(device, &colour_view);
            }
            self.target =
                Some(Target { size, colour_view, depth_view: depth.create_view(&Default::default()), colour });
            self.drawn = None;
        }
        self.target.as_ref().expect("set above")
    }

    /// Encodes an image of the scene into `encoder` unless the target already holds this one; true if it did.
    pub fn render(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        view: &View,
    ) -> bool {
        let size = [view.size[0].max(1), view.size[1].max(1)];
        let key = (
            *view,
            self.mesh.as_ref().map(|m| m.0),
            self.overlay.as_ref().map_or(0, |o| o.0),
            self.points.as_ref().map(|p| p.0),
        );
        if self.drawn == Some(key) && self.target.as_ref().is_some_and(|t| t.size == size) {
            return false;
        }
        let light = Vec3::new(0.35, -0.45, 0.82).normalize();
        let u = Uniforms {
            view_proj: view.view_proj.to_cols_array_2d(),
            radar: [view.radar.x, view.radar.y, view.radar.z, if view.colour_by_range { 1.0 } else { 0.0 }],
            light: [light.x, light.y, light.z, crate::figures::PATCH_COLOUR_MAX_M],
        };
        queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&u));
        self.target(device, size);
        let (Some(target), bind_group) = (&self.target, &self.bind_group) else { return false };
        let [r, g, b] = BACKGROUND;
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("drlisa scene"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &target.colour_view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r, g, b, a: 1.0 }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &target.depth_view,
                depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, bind_group, &[]);
        if let Some((_, vertices, indices, n)) = &self.mesh
            && *n > 0
        {
            pass.set_pipeline(&self.mesh_pipeline);
            pass.set_vertex_buffer(0, vertices.slice(..));
            pass.set_index_buffer(indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..*n, 0, 0..1);
        }
        if let Some((_, Some((buf, n)))) = &self.points {
            pass.set_pipeline(&self.point_pipeline);
            pass.set_vertex_buffer(0, buf.slice(..));
            pass.draw(0..*n, 0..1);
        }
        if let Some((_, parts)) = &self.overlay {
            let pipelines = [&self.footprint_pipeline, &self.line_pipeline, &self.translucent_pipeline];
            for (part, pipeline) in parts.iter().zip(pipelines) {
                if let Some((buf, n)) = part {
                    pass.set_pipeline(pipeline);
                    pass.set_vertex_buffer(0, buf.slice(..));
                    pass.draw(0..*n, 0..1);
                }
            }
        }
        drop(pass);
        self.drawn = Some(key);
        self.renders += 1;
        true
    }

    /// Renders `view` and reads the image back (PNG export, benchmark).
    pub fn render_image(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        view: &View,
    ) -> Result<image::RgbaImage, String> {
        let mut encoder = device.create_command_encoder(&Default::default());
        self.drawn = None;
        self.render(device, queue, &mut encoder, view);
        let target = self.target.as_ref().ok_or("no image rendered")?;
        let [w, h] = target.size;
        let row = (4 * w).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("drlisa scene readback"),
            size: (row * h) as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        encoder.copy_texture_to_buffer(
            target.colour.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &buf,
                layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row), rows_per_image: Some(h) },
            },
            wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
        );
        queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        buf.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| format!("the GPU did not finish: {e}"))?;
        rx.recv().map_err(|e| e.to_string())?.map_err(|e| format!("reading the image back: {e}"))?;
        let data = buf.slice(..).get_mapped_range().map_err(|e| format!("reading the image back: {e}"))?;
        let mut pixels = Vec::with_capacity((4 * w * h) as usize);
        for y in 0..h as usize {
            pixels.extend_from_slice(&data[y * row as usize..y * row as usize + 4 * w as usize]);
        }
        drop(data);
        buf.unmap();
        image::RgbaImage::from_raw(w, h, pixels).ok_or_else(|| "bad image buffer".into())
    }
}

impl Blit {
    fn new(device: &wgpu::Device, format: wgpu::TextureFormat) -> Blit {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("drlisa scene blit"),
            source: wgpu::ShaderSource::Wgsl(BLIT_SHADER.into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("drlisa scene blit"),
            entries: &[
                uniform_entry(0, wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT),
                texture_entry(1, wgpu::ShaderStages::FRAGMENT, false),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("drlisa scene blit"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("drlisa scene blit"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_blit"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: Default::default(),
            depth_stencil: None,
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_blit"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState { format, blend: None, write_mask: wgpu::ColorWrites::ALL })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let uniforms = uniform_buffer::<BlitUniforms>(device, "drlisa scene blit");
        // An sRGB target encodes what the shader writes: hand it linear values so the bytes come out unchanged.
        Blit { pipeline, layout, uniforms, bind_group: None, decode: format.is_srgb() }
    }

    fn bind(&mut self, device: &wgpu::Device, image: &wgpu::TextureView) {
        self.bind_group = Some(device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("drlisa scene blit"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: self.uniforms.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::TextureView(image) },
            ],
        }));
    }
}

/// A uniform buffer binding at `binding`.
fn uniform_entry(binding: u32, visibility: wgpu::ShaderStages) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// A 2-D float texture binding at `binding`.
fn texture_entry(binding: u32, visibility: wgpu::ShaderStages, filterable: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float { filterable },
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    }
}

/// A uniform buffer the size of `T`, written with `queue.write_buffer`.
fn uniform_buffer<T>(device: &wgpu::Device, label: &str) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: std::mem::size_of::<T>() as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// The renderer in egui's callback resources, set up once the window's GPU is known.
pub fn install(render_state: &egui_wgpu::RenderState) {
    let renderer = SceneRenderer::new(&render_state.device, &render_state.queue, Some(render_state.target_format));
    render_state.renderer.write().callback_resources.insert(renderer);
}

/// One frame's scene, handed to egui's renderer.
pub struct SceneCallback {
    pub mesh: Option<Arc<SubmapMesh>>,
    pub points: Option<Arc<TeachPoints>>,
    pub overlay: (u64, Arc<Overlay>),
    pub view: View,
    /// The panel's top-left corner, px.
    pub origin_px: [f32; 2],
}

impl egui_wgpu::CallbackTrait for SceneCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        screen: &egui_wgpu::ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let Some(r) = resources.get_mut::<SceneRenderer>() else { return Vec::new() };
        r.set_mesh(device, self.mesh.as_deref());
        r.set_points(device, self.points.as_deref());
        r.set_overlay(device, self.overlay.0, &self.overlay.1);
        r.render(device, queue, encoder, &self.view);
        if let (Some(b), Some(t)) = (&r.blit, &r.target) {
            let u = BlitUniforms {
                origin: self.origin_px,
                size: [t.size[0] as f32, t.size[1] as f32],
                screen: screen.size_in_pixels.map(|v| v as f32),
                decode: [if b.decode { 1.0 } else { 0.0 }, 0.0],
            };
            queue.write_buffer(&b.uniforms, 0, bytemuck::bytes_of(&u));
        }
        Vec::new()
    }

    fn paint(
        &self,
        info: egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        let Some(r) = resources.get::<SceneRenderer>() else { return };
        let Some(b) = &r.blit else { return };
        let Some(bind_group) = &b.bind_group else { return };
        // The whole screen as viewport (a viewport must lie inside the target, the panel may not): the shader
        // places the image at the panel's corner, and the scissor (the panel's clip rectangle) keeps it inside.
        let [w, h] = info.screen_size_px;
        pass.set_viewport(0.0, 0.0, w as f32, h as f32, 0.0, 1.0);
        pass.set_pipeline(&b.pipeline);
        pass.set_bind_group(0, bind_group, &[]);
        pass.draw(0..6, 0..1);
    }
}

/// A device of the scene's own, for exports and benchmarks without a window: the first adapter wgpu offers
/// (`WGPU_BACKEND` and friends are honoured). Returns the device, its queue and the adapter's description.
pub fn headless_device() -> Result<(wgpu::Device, wgpu::Queue, String), String> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .map_err(|e| format!("no GPU adapter for the 3-D scene: {e}"))?;
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("drlisa scene"),
        required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
        ..Default::default()
    }))
    .map_err(|e| format!("could not open the GPU device ({}): {e}", info.name))?;
    Ok((device, queue, format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::TriangleMesh;
    use crate::viewer::scene::{Camera, OverlayVertex, SubmapMesh};
    use glam::Vec3;

    /// A ground plane seen from above, with one opaque quad of a patch colour on it and one line: the depth
    /// test, the lighting and the exact colour path (vertex bytes → image bytes) on a real device.
    #[test]
    fn renders_the_plane_and_a_footprint_in_its_exact_colour() {
        let (device, queue, adapter) = match headless_device() {
            Ok(d) => d,
            Err(e) => panic!("no wgpu adapter here (Mesa's software one is expected): {e}"),
        };
        let plane = TriangleMesh {
            vertices: vec![
                Vec3::new(-100.0, -100.0, 0.0),
                Vec3::new(100.0, -100.0, 0.0),
                Vec3::new(100.0, 100.0, 0.0),
                Vec3::new(-100.0, 100.0, 0.0),
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        };
        let mesh = SubmapMesh::new(0, &plane, crate::viewer::scene::Detail::Full);
        let colour = crate::figures::colormap::range(0.3);
        let c4 = [colour[0], colour[1], colour[2], 255];
        let q = |x: f32, y: f32| OverlayVertex { position: [x, y, 0.05], colour: c4 };
        let overlay = Overlay {
            footprints: vec![q(-5.0, -5.0), q(5.0, -5.0), q(5.0, 5.0), q(-5.0, -5.0), q(5.0, 5.0), q(-5.0, 5.0)],
            ..Default::default()
        };
        let mut r = SceneRenderer::new(&device, &queue, None);
        r.set_mesh(&device, Some(&mesh));
        r.set_overlay(&device, 1, &overlay);
        let cam = Camera { pitch: 1.5, distance: 60.0, ..Camera::default() };
        let (w, h) = (96, 64);
        let view = View {
            view_proj: cam.view_proj(w as f32 / h as f32, Vec3::ZERO, Vec3::X),
            radar: Vec3::ZERO,
            colour_by_range: false,
            size: [w, h],
        };
        let img = r.render_image(&device, &queue, &view).unwrap();
        assert_eq!(img.dimensions(), (w, h));
        let centre = img.get_pixel(w / 2, h / 2).0;
        assert_eq!(centre, c4, "the footprint keeps the colormap's bytes ({adapter})");
        // Off the quad: the lit grey plane, not the background.
        let side = img.get_pixel(4, h / 2).0;
        assert!(side[0] > 100 && side[0] == side[1], "plane {side:?}");
        // Coloured by range instead: near the radar the colormap's near end.
        let view = View { colour_by_range: true, ..view };
        r.set_overlay(&device, 2, &Overlay::default());
        let img = r.render_image(&device, &queue, &view).unwrap();
        let near = img.get_pixel(w / 2, h / 2).0;
        let yellow = crate::figures::colormap::range(0.0);
        assert!(near[0] > 150 && near[1] > 150 && near[2] < 80, "{near:?} vs {yellow:?}");
        assert_eq!(r.renders, 2);
    }
}
