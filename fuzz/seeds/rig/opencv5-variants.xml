<?xml version="1.0"?>
<opencv_storage>
<cameraMatrix1 type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    700.25 0. 320.5 0. 702.125 240.75 0. 0. 1.</data></cameraMatrix1>
<D1 type_id="opencv-nd-matrix">
  <sizes>
    8</sizes>
  <dt>d</dt>
  <data>
    -0.20000000000000001 0.050000000000000003 0.001 -0.002 0.01
    0.10000000000000001 -0.02 0.0030000000000000001</data></D1>
<cameraMatrix2 type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    690.5 0. 310.25 0. 691. 245.5 0. 0. 1.</data></cameraMatrix2>
<D2 type_id="opencv-nd-matrix">
  <sizes>
    8</sizes>
  <dt>d</dt>
  <data>
    -0.20999999999999999 0.040000000000000001 -0.001 0.002 0.02 0.12
    -0.01 0.0040000000000000001</data></D2>
<R type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    0.99935007582979452 -0.020145316160805754 -0.029893012156105903
    0.019845351159172471 0.99975002916530564 -0.010297631831627843
    0.030092988823861425 0.0096977018283612697 0.99950005833061117</data></R>
<T type_id="opencv-nd-matrix">
  <sizes>
    3</sizes>
  <dt>d</dt>
  <data>
    -0.12 0.0040000000000000001 0.0030000000000000001</data></T>
<imageSize>
  640 480</imageSize>
</opencv_storage>
