//! The lidar scan in the bird's-eye view, drawn by wgpu: one instanced quad per point from
//! a vertex buffer (corners) and an instance buffer (points). No storage buffers, no compute,
//! so it runs on every adapter, GL llvmpipe included.

use std::sync::Arc;

/// The WGSL of the point pass.
const SHADER: &str = r#"
struct U {
    velo_to_cam: mat4x4<f32>,
    view: vec4<f32>,
    params: vec4<f32>,
};
@group(0) @binding(0) var<uniform> u: U;
struct VOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) color: vec4<f32>,
};
fn ramp(t: f32) -> vec3<f32> {
    let a = vec3<f32>(0.19, 0.25, 0.85);
    let b = vec3<f32>(0.10, 0.80, 0.75);
    let c = vec3<f32>(0.95, 0.90, 0.25);
    let d = vec3<f32>(0.95, 0.35, 0.20);
    if (t < 0.33) { return mix(a, b, t / 0.33); }
    if (t < 0.66) { return mix(b, c, (t - 0.33) / 0.33); }
    return mix(c, d, (t - 0.66) / 0.34);
}
@vertex
fn vs(@location(0) corner: vec2<f32>, @location(1) p: vec4<f32>) -> VOut {
    let c = u.velo_to_cam * vec4<f32>(p.xyz, 1.0);
    let x = (c.x - u.view.x) * u.view.z + corner.x * u.params.y;
    let y = (c.z - u.view.y) * u.view.w + corner.y * u.params.z;
    var o: VOut;
    o.pos = vec4<f32>(x, y, 0.0, 1.0);
    var t = clamp((p.z + 2.0) / 3.5, 0.0, 1.0);
    if (u.params.x > 0.5) { t = clamp(p.w, 0.0, 1.0); }
    o.color = vec4<f32>(ramp(t), 1.0);
    return o;
}
@fragment
fn fs(v: VOut) -> @location(0) vec4<f32> {
    return v.color;
}
"#;

/// GPU resources of the point pass, kept in egui-wgpu's callback resources.
pub struct BevGpu {
    pipeline: wgpu::RenderPipeline,
    uniform: wgpu::Buffer,
    bind: wgpu::BindGroup,
    quad: wgpu::Buffer,
    instances: Option<wgpu::Buffer>,
    capacity: u64,
    count: u32,
    key: Option<u64>,
}

/// Bytes of the uniform block: a 4×4 matrix and two vec4.
const UNIFORM_BYTES: u64 = 96;

impl BevGpu {
    /// Creates the pipeline for a colour target of `format`.
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, format: wgpu::TextureFormat) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("ttl-bev-points"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("ttl-bev-uniforms"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("ttl-bev-layout"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let corner_attr = [wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Float32x2,
            offset: 0,
            shader_location: 0,
        }];
        let point_attr = [wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Float32x4,
            offset: 0,
            shader_location: 1,
        }];
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("ttl-bev-pipeline"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                buffers: &[
                    Some(wgpu::VertexBufferLayout {
                        array_stride: 8,
                        step_mode: wgpu::VertexStepMode::Vertex,
                        attributes: &corner_attr,
                    }),
                    Some(wgpu::VertexBufferLayout {
                        array_stride: 16,
                        step_mode: wgpu::VertexStepMode::Instance,
                        attributes: &point_attr,
                    }),
                ],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleStrip,
                ..Default::default()
            },
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format,
                    blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("ttl-bev-uniform"),
            size: UNIFORM_BYTES,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("ttl-bev-bind"),
            layout: &bgl,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: uniform.as_entire_binding(),
            }],
        });
        let corners: [[f32; 2]; 4] = [[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]];
        let quad = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("ttl-bev-quad"),
            size: 32,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        queue.write_buffer(&quad, 0, bytemuck::cast_slice(&corners));
        Self {
            pipeline,
            uniform,
            bind,
            quad,
            instances: None,
            capacity: 0,
            count: 0,
            key: None,
        }
    }

    fn upload(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, key: u64, pts: &[[f32; 4]]) {
        if self.key == Some(key) {
            return;
        }
        let bytes = (pts.len() as u64 * 16).max(16);
        if self.instances.is_none() || self.capacity < bytes {
            self.instances = Some(device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("ttl-bev-points"),
                size: bytes.next_power_of_two(),
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
            self.capacity = bytes.next_power_of_two();
        }
        if let Some(b) = &self.instances
            && !pts.is_empty()
        {
            queue.write_buffer(b, 0, bytemuck::cast_slice(pts));
        }
        self.count = pts.len() as u32;
        self.key = Some(key);
    }
}

/// Registers the point pass with an egui-wgpu render state.
pub fn register(rs: &egui_wgpu::RenderState) {
    let gpu = BevGpu::new(&rs.device, &rs.queue, rs.target_format);
    rs.renderer.write().callback_resources.insert(gpu);
}

/// One frame's draw of the scan.
pub struct BevCallback {
    /// The points (velodyne x, y, z, reflectance).
    pub points: Arc<Vec<[f32; 4]>>,
    /// Identifies the point set (re-uploaded only when it changes).
    pub key: u64,
    /// The uniform block: velodyne → camera (column-major), view, params.
    pub uniforms: [f32; 24],
}

impl egui_wgpu::CallbackTrait for BevCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        _encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        if let Some(g) = resources.get_mut::<BevGpu>() {
            g.upload(device, queue, self.key, &self.points);
            queue.write_buffer(&g.uniform, 0, bytemuck::cast_slice(&self.uniforms));
        }
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        let Some(g) = resources.get::<BevGpu>() else {
            return;
        };
        let Some(inst) = &g.instances else {
            return;
        };
        if g.count == 0 {
            return;
        }
        pass.set_pipeline(&g.pipeline);
        pass.set_bind_group(0, &g.bind, &[]);
        pass.set_vertex_buffer(0, g.quad.slice(..));
        pass.set_vertex_buffer(1, inst.slice(..));
        pass.draw(0..4, 0..g.count);
    }
}
