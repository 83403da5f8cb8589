<!-- Screen-space buffers (mask, uv, position, normal, depth, triangle id) of a textured mesh,
     with pica-mi's rasterizer-style integrator. Load after `import pica_mi; pica_mi.set_variant()`:
       mi.load_file("scenes/raster_buffers.xml", mesh="head.obj", texture="albedo.png")
     Units are millimetres; the camera looks at the origin from +Z. -->
<scene version="3.0.0">
    <default name="mesh" value="head.obj"/>
    <default name="texture" value="albedo.png"/>
    <default name="resolution" value="256"/>
    <default name="distance" value="800"/>

    <integrator type="pica_raster">
        <string name="buffers" value="mask,uv,position,normal,depth,triangle_id"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="22"/>
        <float name="near_clip" value="1"/>
        <float name="far_clip" value="100000"/>
        <transform name="to_world">
            <lookat origin="0, 0, $distance" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="1"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resolution"/>
            <integer name="height" value="$resolution"/>
            <string name="pixel_format" value="rgba"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <shape type="obj" id="head">
        <string name="filename" value="$mesh"/>
        <bsdf type="diffuse">
            <texture type="bitmap" name="reflectance">
                <string name="filename" value="$texture"/>
            </texture>
        </bsdf>
    </shape>
</scene>
