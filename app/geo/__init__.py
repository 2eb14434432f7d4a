"""Where an image lies on the ground (pure: no HTTP, no database).

:mod:`~app.geo.metadata` reads GPS, altitudes, gimbal angles and the camera from EXIF and DJI's XMP packet;
:mod:`~app.geo.cameras` knows the sensor widths of common drone cameras; :mod:`~app.geo.footprint` turns
position, altitude, camera and yaw into a nadir ground footprint and GSD (:func:`~app.geo.footprint.georeference`
says where every number came from and what stays unknown); :mod:`~app.geo.raster` reads a GeoTIFF's
georeference and writes Cloud-Optimized GeoTIFFs; :mod:`~app.geo.orthomosaic` runs the model over an
orthomosaic window by window; :mod:`~app.geo.features` writes GeoJSON and KML; :mod:`~app.geo.volume` reads an
operational volume (GeoJSON or KML polygon) and measures which share of it footprints cover.
"""
