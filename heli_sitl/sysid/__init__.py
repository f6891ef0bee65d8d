"""System identification of section 4 of Kim & Tilbury (2004): the paper's ARX / matrix-log pipeline, a
flybar-aware output-error pipeline, physical parameters (eqs. 31-33), reports. The simulated stand sessions
are test scaffolding (heli_sitl.testing.experiments). See docs/sysid.md.

    from heli_sitl.sysid.pipeline import identify
    results = identify("roll", u, y, params)        # {'paper': AxisResult, 'flybar': AxisResult}
"""
