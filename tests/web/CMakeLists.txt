# The dashboard in a real browser (issue 16): headless Chromium over the DevTools protocol
# against a real daemon. Screenshots of every view are kept in the build tree
# (tests/web/screenshots/) as artifacts.
add_test(NAME Dashboard.WorksInHeadlessChromium
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/dashboard_test.py
          $<TARGET_FILE:shearcelld> ${CMAKE_CURRENT_BINARY_DIR}/screenshots)
set_tests_properties(Dashboard.WorksInHeadlessChromium PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 240)
