"""Real development needles at rest on their scale's start mark, judged by eye.

On 2026-12-18 each of the 80 needles of ``../shared/data/real-needles/*/valid``
was looked at (a crop about the labelled needle): these 50 point at the
start of their scale, the rest (mid-scale, compound or differential scales,
two needles, unclear photos) are left out.  A reading of one of them, on a nominal
0-1 scale with no layout, is right at 0 and wrong where it says more: the one
real-photo measure here that checks the scale marks (the sources label only the
needle).  Keys: source folder / image name before Roboflow's ``.rf.`` suffix #
label index."""

from __future__ import annotations

from pathlib import Path

AT_REST = frozenset(
    (
        "pressure-gauges-v2/104-440-155-hp-gauge_1_jpg#0",
        "pressure-gauges-v2/105-150_PSI_Water_Gauge_Adaptor_jpg#0",
        "pressure-gauges-v2/11-1306gauge_jpg#0",
        "pressure-gauges-v2/12-GE3814-web_jpg#0",
        "pressure-gauges-v2/13-AFC-600-25_jpg#0",
        "pressure-gauges-v2/136-DSC1789_063b813a-872b-49e7-b2d1-8e0a6198a15b_1024x1024_jpg#0",
        "pressure-gauges-v2/142-High-Accurate-Pressure-Gauge-For-Fuel-Air-Oil-Or-Water-0-4bar-0-60psi-NPT-Pressure_jpg#0",
        "pressure-gauges-v2/149-big-img-10_jpg#0",
        "pressure-gauges-v2/154-Oil-Pressure-Gauge-2_jpg#0",
        "pressure-gauges-v2/191-hayward-ecx270861-bottom-mount-pressure-gauge-replacement-for-pool-filter-600x600_jpeg#0",
        "pressure-gauges-v2/2-a1fde6ff-3004-40d2-8033-672efbbf30c6-2560c5624dd6ec0a75237c274628ce6d_jpeg#0",
        "pressure-gauges-v2/203-hyproguage_jpg#0",
        "pressure-gauges-v2/21-hydrant-pressure-gauge-wet-large-100mm_jpg#0",
        "pressure-gauges-v2/227-0034666_mechanical-oil-pressure-gauge-57mm-black_jpeg#0",
        "pressure-gauges-v2/228-017-1-160_96dpi-fit-868x999_jpg#0",
        "pressure-gauges-v2/244-Hydraulic-Pressure-Gauge_jpg#0",
        "pressure-gauges-v2/244-Hydraulic-Pressure-Gauge_jpg#1",
        "pressure-gauges-v2/250-cbc_op_jpg#0",
        "pressure-gauges-v2/252-Pressure-Gauge-Calibration_jpg#0",
        "pressure-gauges-v2/263-CW84685_jpg#0",
        "pressure-gauges-v2/280-PIC_PR_732_14_762_14_de_de_48126-jpg_png#0",
        "pressure-gauges-v2/287-5530011__98538-1587192216_jpg#0",
        "pressure-gauges-v2/29-hydrant-pressure-gauge-dry-small-63mm_jpg#0",
        "pressure-gauges-v2/290-Pressure-Gauge_jpg#0",
        "pressure-gauges-v2/345-3-9-pressure-gauges_01_jpg#0",
        "pressure-gauges-v2/372-Pressure-Gauge-in-Hand_jpg#0",
        "pressure-gauges-v2/386-pressure-gauge_jpeg#0",
        "pressure-gauges-v2/423-W003784_1_Bilder_jpg#0",
        "pressure-gauges-v2/440-1SPE_2016_png#0",
        "pressure-gauges-v2/444-PRESSURE-GAUGE-0-250-BAR-10004663-600x600_jpg#0",
        "pressure-gauges-v2/46-reading-vacuum-pressure-gauge-amazon-pressure-amp-vacuum-gauges-test-measure-amp-inspect-of-reading-vacuum-pressure-gauge_jpg#0",
        "pressure-gauges-v2/469-5730_web_jpg#0",
        "pressure-gauges-v2/496-type-2591-differential-pressure-gauge-ns100-with-1-switch_jpg#0",
        "pressure-gauges-v2/531-6Y5-83660-10-00-2__05179-1601622624_jpg#0",
        "pressure-gauges-v2/551-wika-pressure-gauges-500x500_jpg#0",
        "pressure-gauges-v2/56-19770594_0_jpg#0",
        "pressure-gauges-v2/567-fuel-pressure-test-gauge-inline-adaptor-with-8mm-hose-unions-high-pressure--3--6881-p_jpg#0",
        "pressure-gauges-v2/581-xlarge-greddy_meter_fp_jpg#0",
        "pressure-gauges-v2/588-WIL2600966_jpg#0",
        "pressure-gauges-v2/593-differential-pressure-gauge-500x500_jpg#0",
        "pressure-gauges-v2/621-Rueger-Quickservice-Pressure-gauge-PBX100-PBX150-E_png#0",
        "pressure-gauges-v2/647-preview_jpg#0",
        "pressure-gauges-v2/678-classic-car-24v-electrical-oil-pressure-gauge-and-sender-2661-p_jpg#0",
        "pressure-gauges-v2/71-Gauge_MPa_jpg#0",
        "pressure-gauges-v2/713-201608111726316269_jpg#0",
        "pressure-gauges-v2/735-preview_jpg#0",
        "pressure-gauges-v2/737-preview_jpg#0",
        "pressure-gauges-v2/738-preview_jpg#0",
        "pressure-gauges-v2/741-preview_jpg#0",
        "pressure-gauges-v2/778-Pentair-190058Z-Pressure-Gauge-With-Indicator-1_jpg#0",
    )
)


def needle_key(image_path: Path, index: int) -> str:
    """The key of label ``index`` of a real-needles image in :data:`AT_REST`."""
    return f"{image_path.parents[2].name}/{image_path.name.split('.rf.')[0]}#{index}"
