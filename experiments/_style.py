"""The reports' style: :mod:`mpjax.plotstyle` (layouts, ticks, bands, error bars,
heatmaps), re-exported, and one colour per PI variant and per PC self-motion source in
the paper's order.
"""

from mpjax.pc.summary import PC_COLORS  # noqa: F401  (re-exported)
from mpjax.plotstyle import (  # noqa: F401  (re-exported: the reports' one style)
    DPI,
    FIGURE_WIDTH,
    FONT_SIZE,
    PANEL_HEIGHT,
    SEED_POINTS,
    band,
    bars,
    compact_number,
    figure,
    heatmap,
    legend,
    log_axis,
    save,
    style_axes,
)

#: PI variants in the paper's order (Fig. 3).
PI_ORDER = ("rate", "spike", "spike-lt", "spike-am", "brain")
#: One colour per PI variant (Okabe-Ito): the rate- and brain-inspired PIs keep these
#: colours as PC self-motion sources (:data:`PC_COLORS`).
PI_COLORS = {
    "rate": "#0072b2",
    "spike": "#e69f00",
    "spike-lt": "#cc79a7",
    "spike-am": "#009e73",
    "brain": "#d55e00",
}
#: PC self-motion sources in the paper's order (Fig. 5).
PC_ORDER = ("none", "velocity", "rate-pi", "brain-pi", "oracle")
