# The return pass of calibration-gnss: over the same marker, facing and driving towards -x.
name: calibration-gnss-return
description: calibration-gnss facing the other way, the straight pass towards -x (issue 20)
extends: calibration-gnss
path: {reverse: true}
