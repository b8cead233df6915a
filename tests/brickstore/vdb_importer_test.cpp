// Placeholder: tests land with the code they cover.
#include <gtest/gtest.h>
