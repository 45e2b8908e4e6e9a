"""``slfcl view``: a surface light field shaded per pixel in the browser (WebGL2).

The page is the project's own HTML, JavaScript and GLSL (``static/``, ``glsl/``: one GLSL file
per codec, the twin of its OpenCL shader); its data are the Renderer's shading tables
transcoded into textures (:mod:`.tables`), the scene's meshes as glTF binary (:mod:`.gltf`) and,
for the deferred mode, a G-buffer. :mod:`.export` writes it all as a folder any static server
serves; :mod:`.server` serves it on 127.0.0.1 from memory; :mod:`.browser` drives it in a
headless Chromium (tests, benchmarks). Nothing here imports OpenCL; the meshes need the capture
extra (Mitsuba, trimesh), the browser Playwright.
"""
