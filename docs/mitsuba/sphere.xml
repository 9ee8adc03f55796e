<?xml version="1.0"?>
<!-- A BTF sphere on a grey floor under a low sun. Render with:
     btfdome render leather.btf --renderer mitsuba --scene docs/mitsuba/sphere.xml --out sphere.png
     (the command sets $btf to its BTF; with mitsuba alone, register the plugin first:
     synthesis.mitsuba_bsdf.register(), then mi.load_file("sphere.xml", btf="wood.btf")). -->
<scene version="3.0.0">
    <default name="btf" value="wood.btf"/>
    <integrator type="direct">
        <integer name="emitter_samples" value="1"/>
        <integer name="bsdf_samples" value="0"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="32"/>
        <transform name="to_world">
            <lookat origin="0, -6.5, 3.2" target="0, 0, 0.6" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="4"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="240"/>
            <integer name="height" value="180"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="directional">
        <vector name="direction" value="-0.55, 0.45, -0.70"/>
        <rgb name="irradiance" value="1.0"/>
    </emitter>
    <shape type="sphere">
        <point name="center" value="0, 0, 1"/>
        <float name="radius" value="1"/>
        <bsdf type="btfdome_btf">
            <string name="filename" value="$btf"/>
            <float name="tiles_per_uv" value="2"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="6"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.35"/>
        </bsdf>
    </shape>
</scene>
