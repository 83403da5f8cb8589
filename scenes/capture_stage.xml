<!-- The synthetic capture stage, path traced: a textured head under a studio dome (environment)
     with key and fill area lights, one camera of the rig. Load after
     `import pica_mi; pica_mi.set_variant()`:
       mi.load_file("scenes/capture_stage.xml", mesh="head.obj", texture="albedo.png")
     Units are millimetres; the subject faces +Z. -->
<scene version="3.0.0">
    <default name="mesh" value="head.obj"/>
    <default name="texture" value="albedo.png"/>
    <default name="resolution" value="256"/>
    <default name="spp" value="32"/>

    <integrator type="path">
        <integer name="max_depth" value="4"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="20"/>
        <float name="near_clip" value="1"/>
        <float name="far_clip" value="100000"/>
        <transform name="to_world">
            <lookat origin="250, 60, 860" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resolution"/>
            <integer name="height" value="$resolution"/>
            <string name="pixel_format" value="rgba"/>
        </film>
    </sensor>

    <emitter type="constant">
        <rgb name="radiance" value="0.3, 0.29, 0.28"/>
    </emitter>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="300, 300, 1"/>
            <lookat origin="700, 500, 900" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <emitter type="area">
            <rgb name="radiance" value="4.0, 3.9, 3.7"/>
        </emitter>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="400, 400, 1"/>
            <lookat origin="-900, 150, 800" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <emitter type="area">
            <rgb name="radiance" value="1.6, 1.7, 1.9"/>
        </emitter>
    </shape>

    <shape type="obj" id="head">
        <string name="filename" value="$mesh"/>
        <bsdf type="roughplastic">
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="0.35"/>
            <float name="int_ior" value="1.44"/>
            <texture type="bitmap" name="diffuse_reflectance">
                <string name="filename" value="$texture"/>
            </texture>
        </bsdf>
    </shape>
</scene>
